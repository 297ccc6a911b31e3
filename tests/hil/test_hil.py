"""Controller and plant as separate processes (cosim.hil.orchestrator, cosim.hil.nodes) on 127.0.0.1, ephemeral ports.

Every test bounds its wall time, and every child process is killed and reaped in a ``finally``; the
pids the orchestrator started are checked to be gone afterwards.
"""
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from channel.framing import install_mavutil_dialect
from channel.link import LinkConfig
from channel.udp_forwarder import UdpForwarder
from cosim.record.readback import read_back
from cosim.config import resolve
from cosim.hil.orchestrator import HIL_KEYS, assemble, hil_settings, run_hil
from cosim.hil.transport import read_records
from cosim.loop import run
from tests.keys import write_key

LO = "127.0.0.1"
PY = sys.executable
T = 2 * np.pi


def cfg_of(**over):
    return resolve(overrides={"plant.model": "exact", **over})


def settings(cfg, **over):
    return hil_settings(cfg, {f"hil.{k}": v for k, v in over.items()})


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def assert_children_gone(out: Path):
    pids = json.loads((out / "pids.json").read_text())
    assert all(gone(p) for p in pids.values()), pids


def kill_all(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(5)
        for s in (p.stdin, p.stdout):
            if s:
                s.close()


def plant_periods(path: Path) -> list[dict]:
    return [r for r in read_records(path) if "k" in r and "event" not in r]


def wait_until(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


# ------------------------------------------------------------------------------------------ unit level
def test_hil_keys_have_help_and_valid_defaults():
    for key, spec in HIL_KEYS.items():
        assert key.startswith("hil.") and spec.help
        spec.check(key, spec.default)
    hs = settings(resolve(), time_scale=50)
    assert hs["time_scale"] == 50.0 and hs["deadline_s"] == HIL_KEYS["hil.deadline_s"].default


# ------------------------------------------------------------------------------------------ two processes
def test_agrees_with_single_process_run(tmp_path):
    """A deterministic link (fixed delay, no jitter or loss): the same switch knots, θ, x and error sequence
    as cosim.loop.run, bit for bit.

    The link delay is 2.05 knots (τ = T/10), so θ̂[k] switches at knot 3 in the single-process run; the two
    processes add their real latency (OS, compute, forwarder: about 3 ms of wall time idle, 11 ms with both
    cores busy, spikes to 51 ms with four busy loops) × time scale on top, and agree as long as that stays
    under 0.95 knot: 0.95 τ / 8 = 75 ms of wall time per period at time scale 8 — the stated tolerance of this
    test, 7× the latency measured with two busy-loop processes beside it.
    """
    L = 10
    tau = T / L
    n = 12
    cfg = cfg_of(**{"sim.periods": n, "sim.steps_per_period": L, "channel.delay_s": 2.05 * tau})
    ref = run(cfg, keep="traces")
    assert [t[3] for t in ref.timing] == [3 * tau] * n        # the knot at or after the arrival 2.05τ
    res = run_hil(cfg, tmp_path, settings(cfg, time_scale=8, deadline_s=T / 8), quiet=True,
                  stderr=subprocess.DEVNULL)
    assert_children_gone(tmp_path)
    h = res.extra["hil"]
    assert res.verdict == ref.verdict and res.periods == n and h["deadline_misses"] == 0, h   # "poor": a 0.2 T delay
    assert [t[3] for t in res.timing] == [3 * tau] * n, [t[2] for t in res.timing]
    for k in range(n):
        assert np.array_equal(res.theta[k], ref.theta[k]), k
        assert np.array_equal(res.theta_hat[k], ref.theta_hat[k]), k
        assert np.array_equal(res.x[k], ref.x[k]), k
    assert res.error_sq == ref.error_sq and np.array_equal(res.x_final, ref.x_final)
    assert res.rms == ref.rms
    assert h["latency_s"]["median"] > 0 and h["latency_s"]["p99"] >= h["latency_s"]["median"]
    assert h["frames"]["lost"] == 0 and h["frames"]["sent"] == h["frames"]["delivered"] and h["frames"]["balanced"]
    assert h["signed"] and h["problems"] == []
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["hil"]["deadline_misses"] == 0 and s["periods_completed"] == n
    header = (tmp_path / "periods.csv").read_text().splitlines()[0].split(",")
    assert {"latency_ms", "slack_ms", "compute_us", "status"} <= set(header)
    # the same kind of recording as cosim run: every signal sample of every period, bars per period
    rb = read_back(tmp_path / "run.rrd")
    assert rb["blueprint"]
    from cosim.record.recorder import signal_indices
    assert rb["entities"]["signals/y"]["rows"] == n * len(signal_indices(cfg["sim.steps_per_period"],
                                                                         cfg["record.points_per_period"]))
    assert rb["entities"]["coefficients/theta"]["rows"] == n
    for k in (0, n - 1):  # the replayed traces are the single-process ones
        np.testing.assert_array_equal(res.traces[k].y, ref.traces[k].y)


@pytest.mark.parametrize("trigger", ["periodic", "event"])
def test_plans_under_loss_agree_with_single_process_run(tmp_path, trigger):
    """Packetized predictive control (H = 4) on a link that loses 30 % of the datagrams (the forwarder's link
    has the single-process link's seed, so the same datagrams are lost), with periodic and with event-triggered
    sending (a threshold nothing reaches: it sends when the plant's reported plan has run out): the same plans, the same entries played in the periods whose plan was lost, θ, θ̂ and x bit for
    bit, and the same switch knots, as long as the real latency stays under 0.95 knot on top of the 2.05-knot
    delay: 0.95 τ / 4 = 150 ms of wall time per period at time scale 4 (twice the margin of
    ``test_agrees_with_single_process_run``: this one fails at time scale 8 on a loaded suite, a spike of
    more than 75 ms in one of 16 periods).  N = 21 keeps a plan to two datagrams: with the paper's N = 101 a plan
    is eight, and on a loaded suite the eighth arrived 0.9 s of wall time late once."""
    L, n = 10, 12
    tau = T / L
    cfg = cfg_of(**{"sim.periods": n, "sim.steps_per_period": L, "channel.delay_s": 2.05 * tau,
                    "basis.harmonics": 10, "control.samples": 11,        # plans of 2 datagrams, not 8
                    "control.horizon": 4, "control.iterations": 50, "channel.loss": 0.3, "sim.seed": 1,
                    "channel.trigger": trigger, "channel.trigger_threshold": 1e9})
    ref = run(cfg, keep="traces")
    lost = [k for k, st in enumerate(ref.extra["period_columns"]["status"]) if st not in ("applied", "not_sent")]
    assert lost and any(src is not None and src[1] > 0 for src in ref.plan_source), "seed 1 loses plans"
    res = run_hil(cfg, tmp_path, settings(cfg, time_scale=4, deadline_s=T / 4), quiet=True,
                  stderr=subprocess.DEVNULL)
    assert_children_gone(tmp_path)
    h = res.extra["hil"]
    assert res.periods == n and h["problems"] == [] and h["frames"]["balanced"], h
    assert res.plan_source == ref.plan_source
    assert [t[3] for t in res.timing] == [t[3] for t in ref.timing]
    for k in range(n):
        assert np.array_equal(res.theta[k], ref.theta[k]), k
        assert np.array_equal(res.theta_hat[k], ref.theta_hat[k]), k
        assert np.array_equal(res.x[k], ref.x[k]), k
    assert res.error_sq == ref.error_sq
    if trigger == "event":
        assert res.extra["period_columns"]["sent"] == ref.extra["period_columns"]["sent"]
        assert 0 < sum(ref.extra["period_columns"]["sent"]) < n


def test_fmu_plant_two_processes(tmp_path):
    """The FMU plant in the plant node, delayed switches as above (tolerance 75 ms of wall time)."""
    L = 10
    cfg = resolve(overrides={"plant.model": "fmu", "sim.periods": 8, "sim.steps_per_period": L,
                             "channel.delay_s": 2.05 * T / L})
    ref = run(cfg)
    res = run_hil(cfg, tmp_path, settings(cfg, time_scale=8, deadline_s=T / 8), quiet=True,
                  stderr=subprocess.DEVNULL)
    assert_children_gone(tmp_path)
    assert res.verdict == "ok" and res.periods == 8 and res.extra["hil"]["deadline_misses"] == 0
    assert all(np.array_equal(a, b) for a, b in zip(res.theta, ref.theta))
    assert np.allclose(res.error_sq, ref.error_sq, rtol=1e-12, atol=0)


@pytest.mark.parametrize("policy", ["hold", "zero"])
def test_lossy_link_applies_dropout_policy(tmp_path, policy):
    cfg = cfg_of(**{"sim.periods": 30, "channel.loss": 0.25, "channel.dropout": policy, "sim.seed": 3})
    res = run_hil(cfg, tmp_path, settings(cfg, time_scale=200, deadline_s=T / 200), quiet=True,
                  stderr=subprocess.DEVNULL)
    assert_children_gone(tmp_path)
    h = res.extra["hil"]
    assert res.verdict == "ok" and res.periods == 30
    link = h["forwarders"][0]["link"]
    assert link["lost"] > 0 and h["frames"]["lost"] == link["lost"]
    status = res.extra["period_columns"]["status"]
    misses = [k for k, s in enumerate(status) if s != "applied"]
    assert len(misses) == h["deadline_misses"] > 0
    for k in misses:   # a period without θ̂[k] plays the rule's vector all period
        expect = np.zeros_like(res.theta_hat[k]) if policy == "zero" or k == 0 else res.theta_hat[k - 1]
        assert np.array_equal(res.theta_hat[k], expect), k
    assert h["latency_s"]["n"] == 30 - len(misses)


def test_controller_restart_is_survived(tmp_path):
    """Kill the controller mid-run; the plant holds, reports the peer lost, and resumes on its return.

    The second controller is started before the first is killed (on the same socket, held behind
    ``--wait-go``), so its start-up — 0.7 s idle, over 3 s on a loaded machine — is not raced against the
    plant's remaining periods: it takes over at once when told to, 6 periods after the kill."""
    write_key(tmp_path / "key")           # signed, as nodes started by hand must be
    cfg = cfg_of(**{"sim.periods": 70, "channel.signing_key_file": str(tmp_path / "key")})
    (tmp_path / "config.json").write_text(json.dumps(cfg.values))
    scale = 100.0
    psock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    psock.bind((LO, 0))
    csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    csock.bind((LO, 0))
    cport = csock.getsockname()[1]
    fwd = UdpForwarder((LO, 0), psock.getsockname(), LinkConfig(), time_scale=scale).start()
    common = ["-m", "cosim", "node"]
    opts = ["--config-json", str(tmp_path / "config.json"), "--time-scale", str(scale), "--exit-with-parent"]
    ctrl_cmd = [PY, *common, "controller", *opts, "--control-to", f"{LO}:{fwd.address[1]}",
                "--records", str(tmp_path / "controller.jsonl")]
    procs = []
    try:
        c1 = subprocess.Popen(ctrl_cmd + ["--listen-fd", str(csock.fileno())], pass_fds=[csock.fileno()],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(c1)
        plant = subprocess.Popen([PY, *common, "plant", *opts, "--listen-fd", str(psock.fileno()),
                                  "--state-to", f"{LO}:{cport}", "--wait-go", "--deadline", str(T / scale),
                                  "--records", str(tmp_path / "plant.jsonl")], pass_fds=[psock.fileno()],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(plant)
        c2 = subprocess.Popen(ctrl_cmd + ["--listen-fd", str(csock.fileno()), "--wait-go"],
                              pass_fds=[csock.fileno()], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
        procs.append(c2)
        csock.close()
        psock.close()
        assert c1.stdout.readline().startswith("READY controller")
        assert plant.stdout.readline().startswith("READY plant")
        assert c2.stdout.readline().startswith("READY controller")
        plant.stdin.write("go\n")
        plant.stdin.flush()
        precs = tmp_path / "plant.jsonl"
        assert wait_until(lambda: len(plant_periods(precs)) >= 10, 15)
        c1.send_signal(signal.SIGKILL)
        c1.wait(5)
        k_kill = len(plant_periods(precs))
        assert wait_until(lambda: len(plant_periods(precs)) >= k_kill + 6, 15)
        c2.stdin.write("go\n")                                 # the restart: ready since before the kill
        c2.stdin.flush()
        assert plant.wait(30) == 0
        c2.wait(10)
        stderr = plant.stderr.read()
    finally:
        kill_all(procs)
        fwd.close()
    assert all(gone(p.pid) for p in procs)
    recs = plant_periods(precs)
    assert len(recs) == 70
    status = [r["status"] for r in recs]
    assert all(s == "applied" for s in status[:9])
    gap = [k for k, s in enumerate(status) if s != "applied"]
    assert len(gap) >= 5 and status[-1] == "applied"          # dropout while it was gone, then resumed
    for k in gap:                                              # hold policy
        assert recs[k]["theta_hat"] == recs[k - 1]["theta_hat"]
    events = [r["event"] for r in read_records(precs) if "event" in r]
    assert "peer_lost" in events and "peer_back" in events and "no frames from the controller" in stderr
    res = assemble(cfg, tmp_path, scale, settings(cfg, time_scale=scale))
    assert res.verdict == "ok" and res.extra["hil"]["controller_starts"] == 2
    assert res.extra["hil"]["deadline_misses"] == len(gap)
    # the restarted controller draws the same samples, so θ differs only through the warm start
    ref = run(cfg)
    after = [k for k in range(gap[-1] + 1, 70)]
    assert np.linalg.norm(res.theta[after[-1]] - ref.theta[after[-1]]) < 1e-2 * np.linalg.norm(ref.theta[after[-1]])


def test_ctrl_c_stops_everything_and_keeps_records(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([PY, "-m", "cosim", "hil", "--set", "plant.model=exact", "sim.periods=400",
                          "--time-scale", "50", "--out", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: len(plant_periods(out / "plant.jsonl")) >= 3, 20)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=15)
    finally:
        kill_all([p])
    assert p.returncode == 130, stderr
    assert_children_gone(out)
    s = json.loads((out / "summary.json").read_text())
    assert s["verdict"] == "interrupted" and 3 <= s["periods_completed"] < 400
    assert "interrupted" in stdout


def test_port_in_use_gives_clear_error(tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind((LO, 0))
    port = busy.getsockname()[1]
    try:
        r = subprocess.run([PY, "-m", "cosim", "hil", "--set", "plant.model=exact", "--plant-port", str(port),
                            "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and "already in use" in r.stderr and "hil.plant_port" in r.stderr, r.stderr
        assert not (tmp_path / "x" / "pids.json").exists()             # nothing was started
        r = subprocess.run([PY, "-m", "cosim", "node", "controller", "--set", "plant.model=exact",
                            "--listen", f"{LO}:{port}", "--control-to", f"{LO}:9", "--insecure"],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and f"UDP port {port}" in r.stderr and "already in use" in r.stderr, r.stderr
        r = subprocess.run([PY, "-m", "cosim", "node", "controller", "--set", "plant.model=exact",
                            "--listen", f"{LO}:0", "--control-to", f"{LO}:9"],   # no key, no --insecure
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and "signing is required" in r.stderr and "--insecure" in r.stderr, r.stderr
    finally:
        busy.close()


def test_mavutil_decodes_every_frame(tmp_path):
    """A stock pymavlink.mavutil connection with our dialect sees and decodes every frame of a run."""
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(f"udpin:{LO}:0", dialect=install_mavutil_dialect())
    port = conn.port.getsockname()[1]
    got: list = []
    bad: list = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            if select.select([conn.port], [], [], 0.05)[0]:
                msg = conn.recv_msg()
                while msg is not None:
                    (bad if msg.get_type() == "BAD_DATA" else got).append(msg)
                    msg = conn.recv_msg()

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    cfg = cfg_of(**{"sim.periods": 15})
    try:
        res = run_hil(cfg, tmp_path, settings(cfg, time_scale=100, deadline_s=T / 100), mirror=f"{LO}:{port}",
                      quiet=True, stderr=subprocess.DEVNULL)
        sent = 15 + res.extra["hil"]["frames"]["sent"]          # PLANT_STATE per period + SPARSE_CONTROL frames
        wait_until(lambda: len(got) + len(bad) >= sent, 30)     # the mirror's copies drained (30 s: a guard)
    finally:
        stop.set()
        th.join(2)
        conn.close()
    assert res.verdict == "ok" and not bad
    states = [m for m in got if m.get_type() == "PLANT_STATE"]
    controls = [m for m in got if m.get_type() == "SPARSE_CONTROL"]
    assert [m.k for m in states] == list(range(15))
    assert len(controls) == res.extra["hil"]["frames"]["sent"]
    assert np.allclose(states[3].x[:2], res.x[3])
