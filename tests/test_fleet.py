"""The fleet (cosim/fleet.py): a fleet of one is ``cosim run``, N loops on an infinitely fast medium are N
independent runs, loops on a shared line wait for each other as the medium's rules say, and bad specs
stop before any run with the loop, key and value named."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import fleet
from cosim.config import resolve
from cosim.loop import run


def spec_of(medium: dict, loops: list[dict]) -> fleet.FleetSpec:
    return fleet.parse({"medium": medium, "loop": loops}, "test.toml")


def same_run(a, b) -> None:
    """Two results of the same loop, bit for bit: every period's θ, θ̂, x, error and timing."""
    assert a.verdict == b.verdict and a.periods == b.periods
    assert a.error_sq == b.error_sq and a.rms == b.rms
    assert all(np.array_equal(p, q) for p, q in zip(a.theta, b.theta))
    assert all(np.array_equal(p, q) for p, q in zip(a.theta_hat, b.theta_hat))
    assert all(np.array_equal(p, q) for p, q in zip(a.x, b.x)) and np.array_equal(a.x_final, b.x_final)
    assert a.timing == b.timing


@pytest.mark.parametrize("over", [
    {"plant.model": "exact"},                                            # the paper preset, ideal link
    {"plant.model": "exact", "channel.rate_bps": 2000, "channel.loss": 0.1, "sim.periods": 60},
    {"sim.periods": 30, "channel.rate_bps": 4000, "channel.state_rate_bps": 20000},     # the FMU plant
])
def test_a_fleet_of_one_on_a_private_medium_is_cosim_run(over):
    spec = spec_of({"kind": "private"}, [{"config": "paper", "set": over}])
    fr = fleet.run(spec, alone=False, keep="vectors")
    same_run(fr.results[0], run(resolve("paper", overrides={**over, "channel.enabled": True})))


def test_loops_on_an_infinitely_fast_medium_are_independent_runs():
    loops = [{"set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 40}, "phase_s": ph}
             for s, ph in ((1, 0.0), (2, 0.37), (3, 1.1))]
    loops.append({"set": {"plant.model": "exact", "control.method": "l2", "sim.periods": 25}})
    fr = fleet.run(spec_of({"kind": "shared_fifo"}, loops), alone=False, keep="vectors")
    for lp, r in zip(fr.spec.loops, fr.results):
        same_run(r, run(lp.config))
    assert fr.medium.check_timeline() == []


def test_a_shared_line_makes_the_loops_wait_for_each_other():
    """Three paper loops on one 6000 bit/s line: each frame waits for the line, so the θ̂ of every loop act
    later than on its own 6000 bit/s link, the frames never overlap, and the medium is busy in proportion."""
    loops = [{"set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 30}} for s in (1, 2, 3)]
    shared = fleet.run(spec_of({"kind": "shared_fifo", "rate_bps": 6000}, loops), alone=True)
    private = fleet.run(spec_of({"kind": "private"}, [{"set": {**lp["set"], "channel.rate_bps": 6000,
                                                                "channel.state_rate_bps": 6000}} for lp in loops]),
                        alone=False)
    assert shared.medium.check_timeline() == []
    for s, p in zip(shared.results, private.results):
        ds = [t[3] for t in s.timing if t[3] is not None]
        dp = [t[3] for t in p.timing if t[3] is not None]
        assert np.mean(ds) > np.mean(dp)                  # queued behind the others' frames
    tl = shared.medium.timeline()
    assert all(f.fate == "delivered" for f in tl)
    bits = sum(8 * f.wire_bytes for f in tl)
    end = 30 * 2 * math.pi
    assert shared.utilisation() == pytest.approx(bits / 6000 / end, rel=1e-9)
    s = fleet.summary(shared)
    assert 0 < s["jain_fairness"] <= 1 and s["worst_relative_rms"] >= s["mean_relative_rms"] > 0
    assert [row["loop"] for row in s["loops"]] == [0, 1, 2]
    assert all(row["sent"] == row["delivered"] for row in s["loops"])


@pytest.mark.parametrize("medium", [
    {"kind": "priority", "rate_bps": 5000},
    {"kind": "priority", "rate_bps": 5000, "policy": "edf"},
    {"kind": "tdma", "rate_bps": 20000, "slot_s": 0.05},
    {"kind": "round_robin", "rate_bps": 5000, "token_s": 0.002},
    {"kind": "csma", "rate_bps": 5000, "slot_s": 0.002},
    {"kind": "try_once_discard", "rate_bps": 5000, "slot_s": 0.002},
])
def test_every_medium_carries_a_fleet_and_accounts_for_every_frame(medium):
    loops = [{"set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 20}, "phase_s": 0.1 * s}
             for s in (1, 2, 3)]
    fr = fleet.run(spec_of(medium, loops), alone=False)
    assert fr.medium.check_timeline() == []
    for r in fr.results:
        f = r.extra["channel"]["frames"]
        assert r.periods == 20 and f["balanced"], f
    tl = fr.medium.timeline()
    assert all(f.fate in ("delivered", "lost") for f in tl if f.t_sent < 19 * 2 * math.pi)
    if medium["kind"] == "try_once_discard":
        assert any(f.cause == "discarded" for f in tl)


@pytest.mark.parametrize("medium, loops, words", [
    ({"kind": "token_bus"}, [{}], "medium.kind = 'token_bus'"),
    ({"kind": "shared_fifo", "rate_bps": 0}, [{}], "medium.rate_bps = 0"),
    ({"kind": "shared_fifo"}, [{}, {"set": {"control.mu": -1}}], "[[loop]] 1: control.mu = -1"),
    ({"kind": "shared_fifo"}, [{"set": {"channel.rate_bps": 100}}], "[[loop]] 0: channel.rate_bps = 100"),
    ({"kind": "tdma", "rate_bps": 8000, "slot_s": 0.01, "cycle": [0, 0]}, [{}, {}], "gives loops [1] no slot"),
    ({"kind": "shared_fifo"}, [{"phase_s": -1}], "[[loop]] 0: phase_s = -1"),
    ({"kind": "shared_fifo", "speed": 3}, [{}], "unknown medium keys ['speed']"),
    ({"kind": "shared_fifo"}, [], "no [[loop]] tables"),
    ({"kind": "shared_fifo"}, [{"sett": {}}], "[[loop]] 0: unknown entries ['sett']"),
])
def test_bad_specs_stop_before_any_run(medium, loops, words):
    with pytest.raises(fleet.FleetSpecError) as err:
        spec_of(medium, loops)
    assert words in str(err.value), str(err.value)


THREE = """name = "three"
[medium]
kind = "shared_fifo"
rate_bps = 6000

[[loop]]
set = {"plant.model" = "exact", "sim.seed" = 1, "sim.periods" = 20}

[[loop]]
set = {"plant.model" = "exact", "sim.seed" = 2, "sim.periods" = 20}
phase_s = 2.0

[[loop]]
set = {"plant.model" = "exact", "control.method" = "l2", "sim.seed" = 3, "sim.periods" = 20}
phase_s = 4.0
"""


def test_the_command_writes_the_fleet_and_the_medium(tmp_path, capsys):
    import csv
    import json
    from cosim.cli import main
    (tmp_path / "f.toml").write_text(THREE)
    assert main(["fleet", str(tmp_path / "f.toml"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("cosim fleet three: 3 loops on shared_fifo at 6000 bit/s, utilisation ")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    loops = list(csv.DictReader((tmp_path / "out" / "loops.csv").open()))
    frames = list(csv.DictReader((tmp_path / "out" / "medium.csv").open()))
    assert [r["verdict"] for r in s["loops"]] == ["ok"] * 3 == [r["verdict"] for r in loops]
    assert len(frames) == sum(r["sent"] for r in s["loops"]) + 3 * 20      # control frames + one state each
    assert {f["direction"] for f in frames} == {"state", "control"}
    assert float(loops[0]["rms"]) == s["loops"][0]["rms"]
    assert (tmp_path / "out" / "medium.png").stat().st_size > 10_000


def test_a_bad_spec_is_exit_2_and_writes_nothing(tmp_path, capsys):
    from cosim.cli import main
    (tmp_path / "f.toml").write_text(THREE.replace('kind = "shared_fifo"', 'kind = "ether"'))
    assert main(["fleet", str(tmp_path / "f.toml"), "--out", str(tmp_path / "out")]) == 2
    assert "medium.kind = 'ether'" in capsys.readouterr().err and not (tmp_path / "out").exists()
