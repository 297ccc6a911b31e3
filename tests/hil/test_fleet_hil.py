"""``cosim hil --fleet`` (cosim/hil/fleet.py) and its medium forwarder (channel/medium_forwarder.py): a fleet's
loops as 2N processes through one forwarder agree with the single-process fleet, bit for bit where the
timeline allows; the forwarder keeps the medium's rules on real sockets and refuses what is not its loops'."""
from __future__ import annotations

import json
import math
import socket
import subprocess
import time

import numpy as np
import pytest

from channel.medium import MediumConfig
from channel.medium_forwarder import MediumForwarder, Station
from cosim import fleet
from cosim.hil.fleet import run_hil_fleet
from cosim.hil.orchestrator import hil_settings
from cosim.record.readback import read_back
from tests.hil.test_hil import gone

LO = "127.0.0.1"
T = 2 * math.pi


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LO, 0))
    s.settimeout(5.0)
    return s


def test_three_loops_as_six_processes_agree_with_the_single_process_fleet(tmp_path):
    """Two loops at phase 0 contend for a 40 kbit/s shared line, a third starts 2 s later.  In the
    single-process fleet every θ̂[k] arrives within 0.31 s of kT (the third state and control frames queue
    behind the others' ≈ 37 ms and ≈ 62 ms of wire time); in the processes, which plant's frame comes first
    at t = 0 is a race and every hop adds wall-clock latency × time scale.  Both switch at knot 1 (τ = T/10 =
    0.628 s) as long as that added latency stays under 0.3 s of medium time, 75 ms of wall time at time
    scale 4 — the tolerance of this test, the same as the two-process agreement test's (tests/hil/test_hil.py).
    Then θ, θ̂, x and the errors are bit for bit the single-process fleet's."""
    n, L = 8, 10
    loops = [{"name": name, "phase_s": ph,
              "set": {"plant.model": "exact", "sim.seed": seed, "sim.periods": n, "sim.steps_per_period": L,
                      **({"control.method": "l2"} if name == "c" else {})}}
             for name, seed, ph in (("a", 1, 0.0), ("b", 2, 0.0), ("c", 3, 2.0))]
    spec = fleet.parse({"name": "agree", "medium": {"kind": "shared_fifo", "rate_bps": 40000}, "loop": loops},
                       str(tmp_path / "agree.toml"))
    ref = fleet.run(spec, alone=False, keep="vectors")
    tau = T / L
    for r in ref.results:
        assert [t[3] for t in r.timing] == [tau] * n                      # knot 1, in every period
    assert max(f.t_arrival - f.t_sent for f in ref.medium.timeline()) < 0.31
    assert any(f.queueing_s > 0 for f in ref.medium.timeline())          # the line was contended
    settings = [hil_settings(lp.config, {"hil.time_scale": 4.0, "hil.deadline_s": T / 4}) for lp in spec.loops]
    fr = run_hil_fleet(spec, tmp_path / "hil", settings, quiet=True, stderr=subprocess.DEVNULL, alone=False)
    for pids in json.loads((tmp_path / "hil" / "pids.json").read_text()):
        assert all(gone(p) for p in pids.values()), pids
    assert fr.medium.check_timeline() == []
    assert len(fr.medium.timeline()) == sum(n + r.extra["hil"]["frames"]["sent"] for r in fr.results)
    for lp, got, want in zip(spec.loops, fr.results, ref.results):
        h = got.extra["hil"]
        assert got.verdict == want.verdict and got.periods == n and h["deadline_misses"] == 0, (lp.name, h)
        assert h["problems"] == [] and h["signed"] and h["frames"]["balanced"], h
        assert [t[3] for t in got.timing] == [tau] * n, [t[2] for t in got.timing]
        for k in range(n):
            assert np.array_equal(got.theta[k], want.theta[k]), (lp.name, k)
            assert np.array_equal(got.theta_hat[k], want.theta_hat[k]), (lp.name, k)
            assert np.array_equal(got.x[k], want.x[k]), (lp.name, k)
        assert got.error_sq == want.error_sq and got.rms == want.rms
    # the medium's clock is the fleet's: loop c's first state frame leaves at its phase, 2 s
    first_c = min(f.t_sent for f in fr.medium.timeline() if f.station == 2)
    assert 2.0 <= first_c < 2.0 + 0.1


def test_the_command_writes_the_fleet_and_every_loops_run(tmp_path, capsys):
    from cosim.cli import main
    spec = tmp_path / "f.toml"
    spec.write_text('name = "two"\n[medium]\nkind = "round_robin"\nrate_bps = 40000\ntoken_s = 0.002\n'
                    + "".join(f'[[loop]]\nname = "{nm}"\nset = {{"plant.model" = "exact", "sim.periods" = 4, '
                              f'"sim.seed" = {i}}}\n' for i, nm in enumerate(("p", "q"))))
    code = main(["hil", "--fleet", str(spec), "--time-scale", "10", "--deadline", str(T / 10), "--quiet",
                 "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert printed.startswith("cosim fleet two: 2 loops on round_robin at 40000 bit/s, utilisation ")
    assert "  p: 0 deadline misses of 4 periods" in printed and "signed" in printed
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [row["verdict"] for row in s["loops"]] == ["ok", "ok"] and [row["name"] for row in s["hil"]] == ["p", "q"]
    for name in ("p", "q"):
        assert json.loads((tmp_path / "out" / "loops" / name / "summary.json").read_text())["periods_completed"] == 4
    got = read_back(tmp_path / "out" / "fleet.rrd")
    assert got["entities"]["loops/q/metrics/nonzeros"]["rows"] == 4 and "medium/lanes/p" in got["entities"]


@pytest.mark.parametrize("medium, args, words", [
    ('kind = "try_once_discard"\nrate_bps = 9000\nslot_s = 0.01', [], "try_once_discard"),
    ('kind = "private"', [], "medium.kind = 'private'"),
    ('kind = "shared_fifo"', ["--set", "sim.periods=3"], "--set cannot be given with it"),
    ('kind = "shared_fifo"', ["paper"], "CONFIG cannot be given with it"),
])
def test_what_a_hil_fleet_cannot_run_stops_before_any_process(tmp_path, capsys, medium, args, words):
    from cosim.cli import main
    spec = tmp_path / "f.toml"
    spec.write_text(f'[medium]\n{medium}\n[[loop]]\nset = {{"plant.model" = "exact"}}\n')
    assert main(["hil", "--fleet", str(spec), "--out", str(tmp_path / "out"), *args]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out" / "pids.json").exists()


def test_the_forwarder_times_frames_by_the_medium_and_drops_foreign_ones():
    """Station 0's control frames on a 8000 bit/s shared_fifo at time scale 10: a 72-byte datagram (100 wire
    bytes, 0.1 s of medium time) arrives 10 ms of wall time after it is sent, from the forwarder's own
    address; the same bytes from another socket are counted foreign and never forwarded; the state
    direction of station 1 is a different port of the same medium, so a frame there waits for the line."""
    a_tx, a_rx, b_tx, b_rx, stranger = udp(), udp(), udp(), udp(), udp()
    stations = [Station(state_from=b_tx.getsockname(), state_to=b_rx.getsockname(),
                        control_from=a_tx.getsockname(), control_to=a_rx.getsockname()),
                Station(state_from=b_tx.getsockname(), state_to=b_rx.getsockname(),
                        control_from=a_tx.getsockname(), control_to=a_rx.getsockname())]
    fwd = MediumForwarder(MediumConfig(kind="shared_fifo", rate_bps=8000), stations, time_scale=10.0)
    try:
        fwd.start(time.monotonic())
        stranger.sendto(b"x" * 72, fwd.address(0, "control"))
        t_sent = time.monotonic()
        a_tx.sendto(b"y" * 72, fwd.address(0, "control"))
        b_tx.sendto(b"z" * 72, fwd.address(1, "state"))       # queues behind station 0's frame
        data, src = a_rx.recvfrom(2048)
        t_first = time.monotonic() - t_sent
        data2, src2 = b_rx.recvfrom(2048)
        t_second = time.monotonic() - t_sent
        assert data == b"y" * 72 and src == fwd.source_address(0, "control")
        assert data2 == b"z" * 72 and src2 == fwd.source_address(1, "state")
        assert 0.009 <= t_first < 0.009 + 0.05 and t_second >= 0.019
        a_rx.settimeout(0.2)
        with pytest.raises(socket.timeout):               # the stranger's datagram never comes
            a_rx.recvfrom(2048)
        s = fwd.stats(0, "control")
        assert (s.read, s.received, s.foreign, s.forwarded) == (2, 1, 1, 1)
        assert s.port["delivered"] == 1 and fwd.held_bytes[0] == 0
    finally:
        fwd.close()
        for s_ in (a_tx, a_rx, b_tx, b_rx, stranger):
            s_.close()
    tl = fwd.medium.timeline()
    assert [f.station for f in tl] == [0, 1] and tl[1].t_start == pytest.approx(tl[0].t_end)
    assert fwd.medium.check_timeline() == []


def test_a_flood_from_the_accepted_sender_is_bounded():
    """The medium holds at most max_held_bytes: a sender that floods a slow line has the excess dropped
    before the medium (dropped_full), counted, and the forwarder's memory stays bounded."""
    tx, rx = udp(), udp()
    st = Station(state_from=tx.getsockname(), state_to=rx.getsockname(), control_from=tx.getsockname(),
                 control_to=rx.getsockname())
    fwd = MediumForwarder(MediumConfig(kind="shared_fifo", rate_bps=1000), [st], time_scale=1.0,
                          max_held_bytes=20 * (100 + 512))
    try:
        fwd.start(time.monotonic())
        for _ in range(200):
            tx.sendto(b"f" * 100, fwd.address(0, "state"))
        deadline = time.monotonic() + 5
        while fwd.stats(0, "state").read < 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        s = fwd.stats(0, "state")
        held, most = fwd.held_bytes
        assert s.read == 200 and s.received == 20 and s.dropped_full == 180
        assert most <= 20 * (100 + 512) and held <= most
    finally:
        fwd.close()
        tx.close()
        rx.close()
