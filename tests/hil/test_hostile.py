"""The HIL nodes under hostile traffic: forged, malformed, replayed and flooding datagrams from another
process on 127.0.0.1 (``channel.attack``) must not stop, hang or steer a node, and what happened is in
the verdict and the accounts.

Live tests bound their wall time and kill every child in a ``finally``.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from channel.framing import FrameCodec
from channel.link import LinkConfig
from channel.udp_forwarder import UdpForwarder
from cosim.config import resolve
from cosim.hil.nodes import ControllerNode
from cosim.hil.accounts import frame_accounts, node_problems
from cosim.hil.orchestrator import assemble, hil_settings
from cosim.hil.transport import Records, StopFlag, read_records
from cosim.loop import run
from cosim.network.settings import SENSOR_ID
from tests.keys import write_key

LO = "127.0.0.1"
PY = sys.executable
T = 2 * np.pi


def cfg_of(**over):
    return resolve(overrides={"plant.model": "exact", **over})


def free_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind((LO, 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def attacker(ports: list[int], duration: float, rate: float, seed: int, period_wall: float,
             signed_forgeries: bool = False) -> subprocess.Popen:
    """A separate attacker process: every kind of datagram, round robin over the ports."""
    targets = [a for p in ports for a in ("--target", f"{LO}:{p}")]
    return subprocess.Popen([PY, "-m", "channel.attack", *targets, "--n-coeffs", "101", "--basis", "complex",
                             "--n-states", "2", "--count", "200000", "--duration", str(duration), "--rate",
                             str(rate), "--seed", str(seed), "--period-wall", str(period_wall)]
                            + (["--signed-forgeries"] if signed_forgeries else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def attack_stats(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------ unit level
def test_controller_node_refuses_states_that_cannot_be_ours(tmp_path):
    """A forged PLANT_STATE for the last period, a huge k, a future k or the wrong n_states neither ends,
    hangs, crashes nor steers the controller node: each is a counted rejection, and the genuine state of
    period 0 is answered; a stop request ends it within a poll interval."""
    cfg = cfg_of(**{"sim.periods": 20})
    csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    csock.bind((LO, 0))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind((LO, 0))
    sink.settimeout(5)
    stop = StopFlag()
    records = Records(tmp_path / "controller.jsonl")
    node = ControllerNode(cfg, csock, sink.getsockname(), 50.0, records, stop, t0=time.monotonic())
    th = threading.Thread(target=node.run, daemon=True)
    th.start()
    forger = FrameCodec(*SENSOR_ID)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for frame in (forger.state_frame(19, [0.1, 0.2]),            # the last period: used to end it
                      forger.state_frame(2**32 - 1, [0.1, 0.2]),      # used to hang it (skip-ahead)
                      forger.state_frame(10, [0.1, 0.2]),             # a future period: used to skip
                      forger.state_frame(0, [0.1, 0.2, 0.3])):        # wrong n_states: used to crash it
            tx.sendto(frame, csock.getsockname())
        time.sleep(0.2)
        assert th.is_alive()
        tx.sendto(FrameCodec(*SENSOR_ID).state_frame(0, [0.0, 0.0]), csock.getsockname())
        reply = FrameCodec().parse(sink.recv(4096))
        assert (reply.message, reply.k) == ("SPARSE_CONTROL", 0)
        assert th.is_alive()
        t_stop = time.monotonic()
        stop.reason = "test"
        th.join(2)
        assert not th.is_alive() and time.monotonic() - t_stop < 0.5
    finally:
        stop.reason = stop.reason or "test"
        th.join(2)
        for s in (csock, sink, tx):
            s.close()
        records.close()
    recs = read_records(tmp_path / "controller.jsonl")
    assert [r["k"] for r in recs if "k" in r and "event" not in r] == [0]
    end = recs[-1]
    assert end["event"] == "end" and end["rx"]["rejected_by"] == {"future_period": 3, "header(n_states)": 1}


def test_frame_accounts_balance_and_never_clamp():
    fwd = [{"foreign": 7, "dropped_full": 1, "link": {"lost": 3, "in_flight": 1, "corrupted": 2}}]
    rx = {"complete": 0, "accepted": 90, "ignored": 2, "late": 1, "rejected": 2, "duplicate": 5, "foreign": 40,
          "rejected_by": {"crc(checksum)": 2}, "foreign_by": {"source": 40}}
    a = frame_accounts(100, rx, fwd)
    assert (a["delivered"], a["corrupted"], a["lost"], a["foreign"], a["unaccounted"], a["balanced"]) == \
        (92, 2, 5, 47, 0, True) and a["forged"] == 0
    # more frames seen than sent (foreign frames miscounted as genuine): shown, not clamped to zero
    b = frame_accounts(90, rx, fwd)
    assert b["lost"] == -5 and b["balanced"] is False


def test_forged_rejections_neither_unbalance_nor_cancel_real_losses():
    """Ten datagrams from the peer's address that fail the checks (a raw-socket forger): before, they were
    charged to the controller's frames — a clean run did not balance, and ten real losses cancelled them."""
    fwd = [{"foreign": 0, "dropped_full": 0, "link": {"lost": 3, "in_flight": 1, "corrupted": 2}}]
    rx = {"accepted": 93, "late": 1, "rejected": 12, "rejected_by": {"crc(checksum)": 2, "bad_signature(signature)": 10}}
    a = frame_accounts(100, rx, fwd)
    assert (a["forged"], a["lost"], a["balanced"]) == (10, 4, True)
    fwd[0]["link"]["lost"] = 13                            # ten more real losses: still seen as losses
    rx["accepted"] = 83
    b = frame_accounts(100, rx, fwd)
    assert (b["forged"], b["lost"], b["lost_on_link"], b["balanced"]) == (10, 14, 13, True)


def test_node_problems_from_end_records_and_exit_codes():
    ok_end = {"event": "end", "verdict": "ok"}
    start = {"event": "start"}
    assert node_problems(ok_end, [start, ok_end], {"controller": 0, "plant": 0}) == []
    assert node_problems(ok_end, [start, ok_end], {"controller": -15, "plant": 0}) == []   # our SIGTERM
    assert node_problems(ok_end, [start, ok_end], {"controller": -9, "plant": 0})[0][0] == "failed"
    vanished = node_problems(ok_end, [start], {"controller": 1, "plant": 0})
    assert vanished[0][0] == "failed" and "without its end record" in vanished[0][1]
    degraded = node_problems(ok_end, [start, {"event": "end", "verdict": "degraded", "message": "2 periods"}], {})
    assert degraded == [("degraded", "controller node: 2 periods")]


# ------------------------------------------------------------------------------------------ live attacks
# The attacked runs compare θ bit for bit with the single-process run, which holds while the real latency
# (OS, compute, forwarder) stays under 0.95 knot. With an attacker, four processes share the 2 cores and a
# node was seen stalled for 39 ms once, so these runs use L = 10 knots per period: 0.95 τ / 8 = 75 ms of
# wall time at time scale 8 (test_hil.py's unattacked runs use the same), against latency spikes of 15-20 ms
# measured with two busy-loop processes beside them (51 ms with four).
KNOTS = 10


def _hil_under_attack(tmp_path: Path, insecure: bool, n: int = 10, scale: float = 8.0):
    """cosim hil (the CLI a user types) with a fixed delay of 2.05 knots, attacked on all three ports."""
    L = KNOTS
    over = {"sim.periods": n, "sim.steps_per_period": L, "channel.delay_s": 2.05 * T / L}
    cfg = cfg_of(**over)
    plant_port, ctrl_port, link_port = free_ports(3)
    out = tmp_path / ("insecure" if insecure else "signed")
    sets = [a for k, v in over.items() for a in ("--set", f"{k}={v!r}")]
    # the insecure run sends the states through a second forwarder too (hil.state_link = forwarder)
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", *sets, "--time-scale", str(scale),
           *(["--state-link", "forwarder"] if insecure else []),
           "--deadline", str(T / scale), "--plant-port", str(plant_port), "--controller-port", str(ctrl_port),
           "--link-port", str(link_port), "--out", str(out), "--no-rerun", "--quiet"] + (["--insecure"] * 2 if insecure
                                                                                         else [])
    run_s = n * T / scale
    atk = attacker([plant_port, ctrl_port, link_port], duration=run_s + 3, rate=600, seed=5, period_wall=T / scale)
    t0 = time.monotonic()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=run_s + 60)
        wall = time.monotonic() - t0
        stats = attack_stats(atk)                    # it ends by its own duration
    finally:
        if atk.poll() is None:
            atk.kill()
    pids = json.loads((out / "pids.json").read_text())
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    res = assemble(cfg, out, scale, hil_settings(cfg, {"hil.time_scale": scale, "hil.deadline_s": T / scale}))
    return cfg, r, res, json.loads((out / "summary.json").read_text()), stats, wall, run_s


@pytest.mark.parametrize("insecure", [False, True], ids=["signed", "insecure"])
def test_cosim_hil_under_attack_equals_the_clean_run(tmp_path, insecure):
    """Signed (default) or not, the nodes take datagrams only from their peer's address and check every
    one, so an attacker on every port changes nothing: exit 0, verdict ok, the θ sequence and RMS of the
    single-process run (tolerance: 0.95 knot = 75 ms of wall latency, see KNOTS),
    and every attack datagram that reached a node is counted foreign."""
    cfg, r, res, summary, stats, wall, run_s = _hil_under_attack(tmp_path, insecure)
    assert r.returncode == 0, r.stdout + r.stderr
    assert wall < run_s + 30
    ref = run(cfg)
    h = summary["hil"]
    assert summary["verdict"] == "ok" and h["problems"] == [] and h["signed"] is (not insecure), h
    for k in range(cfg["sim.periods"]):
        assert np.array_equal(res.theta[k], ref.theta[k]), k
        assert np.array_equal(res.theta_hat[k], ref.theta_hat[k]), k
    assert res.rms == ref.rms
    assert sum(stats["sent"].values()) > 1000
    frames = h["frames"]
    assert frames["foreign"] > 100 and frames["balanced"] and frames["lost"] == 0, frames
    assert h["controller_rx"]["foreign"] > 100 and h["controller_rx"]["accepted"] == cfg["sim.periods"]


def _hand_started_under_attack(tmp_path: Path, cfg, scale: float, key: bool, rate: float):
    """Plant and controller started by hand without --peer (every datagram reaches the receive path), the
    controller sending to the plant through a forwarder with the configured delay (``channel.delay_s``),
    both nodes attacked from before the start to after the end."""
    n = cfg["sim.periods"]
    if key:
        write_key(tmp_path / "key")
        cfg = cfg.replace(**{"channel.signing_key_file": str(tmp_path / "key")})
    (tmp_path / "config.json").write_text(json.dumps(cfg.values))
    pport, cport = free_ports(2)
    fwd = UdpForwarder((LO, 0), (LO, pport), LinkConfig(delay_s=cfg["channel.delay_s"]), time_scale=scale).start()
    common = [PY, "-m", "cosim", "node"]
    opts = ["--config-json", str(tmp_path / "config.json"), "--time-scale", str(scale), "--exit-with-parent",
            "--deadline", str(T / scale)] + ([] if key else ["--insecure"])
    procs = []
    atk = None
    try:
        ctrl = subprocess.Popen(common + ["controller", *opts, "--listen", f"{LO}:{cport}", "--control-to",
                                          f"{LO}:{fwd.address[1]}", "--records", str(tmp_path / "controller.jsonl")],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(ctrl)
        plant = subprocess.Popen(common + ["plant", *opts, "--listen", f"{LO}:{pport}", "--state-to",
                                           f"{LO}:{cport}", "--wait-go", "--records", str(tmp_path / "plant.jsonl")],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(plant)
        assert ctrl.stdout.readline().startswith("READY controller")
        assert plant.stdout.readline().startswith("READY plant")
        atk = attacker([pport, cport], duration=n * T / scale + 2, rate=rate, seed=9, period_wall=T / scale,
                       signed_forgeries=key)
        time.sleep(0.3)                              # the attack starts before the run
        plant.stdin.write("go\n")
        plant.stdin.flush()
        assert plant.wait(n * T / scale + 30) == 0
        assert ctrl.wait(10) in (0, 1)               # ends by itself once the plant is quiet
        stats = attack_stats(atk)
    finally:
        if atk is not None and atk.poll() is None:
            atk.kill()
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(5)
        fwd.close()
    res = assemble(cfg, tmp_path, scale, hil_settings(cfg, {"hil.time_scale": scale}))
    ctrl_end = [r for r in read_records(tmp_path / "controller.jsonl") if r.get("event") == "end"][-1]
    plant_end = [r for r in read_records(tmp_path / "plant.jsonl") if r.get("event") == "end"][-1]
    assert res.periods == n and ctrl_end["answered_to"] == n and ctrl_end["errors"] == 0
    assert sum(stats["sent"].values()) > 1000
    return res, plant_end["rx"], ctrl_end["rx"]


def test_hand_started_insecure_nodes_survive_forgeries_that_reach_them(tmp_path):
    """--insecure: nothing stops, hangs or crashes the nodes; the run ends on time with every period; each
    datagram is a counted outcome; and the verdict says whether forged states or commands were acted on
    (unsigned, they can be: forgeries with the genuine ids and a plausible k arrive first)."""
    res, prx, crx = _hand_started_under_attack(tmp_path, cfg_of(**{"sim.periods": 30}), 50.0, key=False, rate=1500)
    assert crx["rejected"] > 50 and prx["rejected"] > 50
    assert "future_period" in prx["rejected_by"] and "future_period" in crx["rejected_by"]
    assert prx["foreign_by"]["peer_id"] > 10 and crx["foreign_by"]["peer_id"] > 10
    plant_x = {r["k"]: r["x"] for r in read_records(tmp_path / "plant.jsonl") if "k" in r and "event" not in r}
    ctrl_x = {r["k"]: r["x"] for r in read_records(tmp_path / "controller.jsonl") if "k" in r and "event" not in r}
    forged = [k for k in ctrl_x if k in plant_x and ctrl_x[k] != plant_x[k]]
    problems = res.extra["hil"]["problems"]
    assert bool(forged) == any("states the plant did not send" in p for p in problems), (forged, problems)
    assert (res.verdict == "degraded") == bool(problems), (res.verdict, problems)


def test_hand_started_signed_nodes_refuse_every_forgery(tmp_path):
    """The same attack on signed nodes (forgeries unsigned or signed with a wrong key, genuine ids, every
    kind): all refused by the signature check, so the run equals the single-process one (2.05-knot delay,
    tolerance 0.95 knot = 75 ms of wall latency at time scale 8, see KNOTS) with verdict ok."""
    L = KNOTS
    cfg = cfg_of(**{"sim.periods": 10, "sim.steps_per_period": L, "channel.delay_s": 2.05 * T / L})
    res, prx, crx = _hand_started_under_attack(tmp_path, cfg, 8.0, key=True, rate=600)
    ref = run(cfg)
    assert res.verdict == "ok" and res.extra["hil"]["problems"] == [], res.message
    for k in range(cfg["sim.periods"]):
        assert np.array_equal(res.theta[k], ref.theta[k]), k
        assert np.array_equal(res.theta_hat[k], ref.theta_hat[k]), k
    assert res.rms == ref.rms
    assert prx["rejected_by"]["bad_signature(signature)"] > 50 and crx["rejected_by"]["bad_signature(signature)"] > 50
    assert prx["complete"] == crx["accepted"] == cfg["sim.periods"]


# ------------------------------------------------------------------------------------------ soak
def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@pytest.mark.slow
def test_soak_lossy_reordering_duplicating_link_memory_flat_accounts_balanced(tmp_path):
    """1500 periods at time scale 200 through a link that loses, reorders and duplicates, with an attacker
    flooding both nodes and the forwarder: both nodes' resident memory is flat after warm-up (< 3 MB growth
    from 20 % to 95 % of the run, measured on the run's own duration, so a loaded machine that runs slower is
    judged at the same progress: the receive path's bounded digests and windows fill, nothing else grows), and
    so is the `cosim hil` process's, which runs the forwarders (< 2 MB: the link's fate ledger is a window; it
    runs as a user runs it, in a process of its own: a test worker's RSS says nothing), no process is left, and the accounts balance: sent = delivered + late + corrupted + lost, with lost = what the link lost.  Wall clock: a period is
    31 ms of wall time and θ̂'s deadline 0.4 of it (12.6 ms); a later frame counts as late, and the accounts
    must balance whatever the latency.  (At time scale 300, 21 ms per period, this test failed in two of five
    suites run on pytest-xdist with both cores busy, reason not captured: time scale 200 and the progress-based
    memory samples are the mitigation, not a proof.)"""
    n, scale = 1500, 200.0
    over = {"sim.periods": n, "channel.loss": 0.1, "channel.reorder": 0.2, "channel.reorder_delay_s": 0.3,
            "channel.duplicate": 0.2, "sim.seed": 2}
    samples: dict[int, list[tuple[float, int]]] = {}
    done = threading.Event()
    t_run = n * T / scale
    ports = free_ports(3)
    # `cosim hil` as a user runs it, in a process of its own (it runs the forwarders), sampled with the nodes
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", *[f"{k}={v!r}" for k, v in over.items()],
           "--time-scale", str(scale), "--deadline", str(0.4 * T / scale), "--plant-port", str(ports[0]),
           "--controller-port", str(ports[1]), "--link-port", str(ports[2]), "--out", str(tmp_path), "--no-rerun",
           "--quiet"]
    atk = attacker(ports, duration=t_run + 5, rate=300, seed=9, period_wall=T / scale)
    hil = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def sample():
        pids_file = tmp_path / "pids.json"
        while not done.is_set():
            if pids_file.exists():
                try:
                    pids = json.loads(pids_file.read_text())
                except json.JSONDecodeError:
                    pids = {}
                for pid in [*pids.values(), hil.pid]:
                    rss = _rss_kb(pid)
                    if rss is not None:
                        samples.setdefault(pid, []).append((time.monotonic(), rss))
            done.wait(0.25)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        hil.wait(timeout=t_run * 3 + 120)
    finally:
        done.set()
        th.join(2)
        if atk.poll() is None:
            atk.kill()
        if hil.poll() is None:
            hil.kill()
    pids = json.loads((tmp_path / "pids.json").read_text())
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    summary = json.loads((tmp_path / "summary.json").read_text())
    h = summary["hil"]
    assert h["periods"] == n and summary["verdict"] == "ok", (summary["verdict"], summary["message"])
    f = h["frames"]
    assert f["balanced"] and f["lost"] == f["lost_on_link"] + f["in_flight"] + f["dropped_by_forwarder"], f
    assert f["sent"] == f["delivered"] + f["late"] + f["corrupted"] + f["lost"]
    assert f["lost_on_link"] > 0.05 * f["sent"] and f["duplicate"] > 0.1 * f["sent"], f
    assert f["rejected"] == 0 and h["signed"], f      # signed, reordered and duplicated: nothing refused
    assert f["foreign"] > 100, f                       # the flood reached the plant and the forwarder
    # the run is while the nodes live; after it `cosim hil` reads their records and judges the run (≈ 300 MB for
    # 2-3 s), which is not the forwarders' memory and, sampled, would depend on how long that phase takes
    run_end = min(samples[pid][-1][0] for pid in pids.values() if samples.get(pid))
    for role, pid in [*pids.items(), ("cosim hil (the forwarders)", hil.pid)]:
        series = [s for s in samples.get(pid, []) if s[0] <= run_end]
        t0, span = series[0][0], series[-1][0] - series[0][0]      # the run as it went, not as planned
        assert span > 0.5 * t_run, (role, span, t_run)
        early = [r for t, r in series if t - t0 > 0.2 * span]
        late = [r for t, r in series if t - t0 > 0.95 * span]
        assert early and late, (role, len(series))
        growth_mb = (late[0] - early[0]) / 1024
        print(f"{role}: RSS {early[0] / 1024:.1f} MB at 20 %, {late[0] / 1024:.1f} MB at 95 % of the run")
        assert growth_mb < (2.0 if pid == hil.pid else 3.0), (role, growth_mb)


def test_a_vanished_node_fails_the_run_and_its_records_are_kept(tmp_path):
    """SIGKILL the controller of a cosim hil run: the plant finishes under its dropout rule, and the verdict
    is failed with the reason (no end record, killed by SIGKILL), not ok; the records up to then are kept."""
    import signal as sig
    from cosim.hil.orchestrator import run_hil
    cfg = cfg_of(**{"sim.periods": 40})
    scale = 40.0
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(res=run_hil(
        cfg, tmp_path, hil_settings(cfg, {"hil.time_scale": scale}), quiet=True, stderr=subprocess.DEVNULL,
        record=False)))
    th.start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            recs = read_records(tmp_path / "controller.jsonl")
            if sum("k" in r and "event" not in r for r in recs) >= 10:
                break
            time.sleep(0.02)
        pid = json.loads((tmp_path / "pids.json").read_text())["controller"]
        os.kill(pid, sig.SIGKILL)
    finally:
        th.join(60)
    res = out["res"]
    assert res.periods == 40 and res.verdict == "failed", (res.verdict, res.message)
    assert "ended without its end record" in res.message and "SIGKILL" in res.message
    answered = [r["k"] for r in read_records(tmp_path / "controller.jsonl") if "k" in r and "event" not in r]
    assert len(answered) >= 10 and res.extra["hil"]["deadline_misses"] >= 40 - len(answered) - 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["verdict"] == "failed"
