"""The L2 (packetized predictive) loop under dropouts (cosim/studies/stability/dropouts.py): the maps between
arrivals are the closed loop's own, the worst cycle replayed grows as its product's ρ, the bounds nest and
bracket, and what they prove matches the loop (an unstable plant: H = 1 diverges with one loss in two, a plan
of 4 survives 8 in a row)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.config import resolve
from cosim.studies.stability.dropouts import bounds, interval_maps, replay, run_pattern


def cfg_of(preset="paper", small=True, **over):
    """The preset on the exact path with the L2 law; ``small``: N = 21 and L = 40, for the loop-level checks."""
    size = {"basis.harmonics": 10, "control.samples": 21, "sim.steps_per_period": 40} if small else {}
    return resolve(preset, overrides={"plant.model": "exact", "control.method": "l2", **size, **over})


@pytest.mark.parametrize("H, rule", [(1, "hold"), (2, "zero"), (3, "last_value"), (3, "hold")])
def test_the_maps_between_arrivals_are_the_closed_loops(H, rule):
    """x at the next arrival after m − 1 losses, from the loop itself (controller, plan buffer, exact plant),
    equals M_m x (1e-10 relative), for m = 1..5."""
    cfg = cfg_of(**{"control.horizon": H, "channel.dropout": rule})
    maps = interval_maps(cfg, 4)
    x0 = np.array([0.7, -0.4])
    for m, M in enumerate(maps, start=1):
        xs = run_pattern(cfg, {0, m}, m + 1, x0)
        want = M @ x0
        assert np.max(np.abs(xs[m] - want)) <= 1e-10 * max(1.0, np.abs(want).max()), (m, xs[m], want)


def test_without_losses_the_bound_is_the_l2_loops_spectral_radius():
    from cosim.studies.stability.l2 import L2LoopMap
    cfg = cfg_of()
    b = bounds(interval_maps(cfg, 0))
    rho = L2LoopMap(cfg).spectral_radius(cfg["control.mu2"])
    assert b.lower == b.upper == pytest.approx(rho, rel=1e-9) and b.verdict == "proven stable"


def test_the_bounds_nest_bracket_and_the_worst_cycle_replays_at_its_rho():
    cfg = cfg_of("unstable", **{"control.horizon": 2})
    previous = None
    for d in (1, 2, 3):
        b = bounds(interval_maps(cfg, d), max_length=5)
        assert b.lower <= b.upper * (1 + 1e-12)
        if previous is not None:                      # more patterns allowed: never a smaller ρ̂
            assert b.lower >= previous.lower * (1 - 1e-12)
        rep = replay(cfg, b.lower_product, cycles=10, x0=(1.0, 1.0))
        assert rep["growth_per_cycle"] == pytest.approx(b.lower ** len(b.lower_product), rel=1e-6)
        previous = b


def test_what_the_bounds_prove_is_what_the_loop_does():
    """On the unstable plant the L2 loop without plans diverges when every other packet is lost; with a plan of
    four periods it converges under every pattern of up to eight losses in a row — and a random such pattern,
    run in the loop, converges."""
    cfg1 = cfg_of("unstable", small=False, **{"control.horizon": 1})
    assert bounds(interval_maps(cfg1, 0)).verdict == "proven stable"          # without losses it converges
    one = bounds(interval_maps(cfg1, 1), max_length=6)
    assert one.verdict == "proven unstable" and one.pattern() == "✓✗"
    assert replay(cfg1, (2,), cycles=8, x0=(1.0, 1.0))["growth_per_cycle"] > 1
    cfg4 = cfg_of("unstable", small=False, **{"control.horizon": 4})
    four = bounds(interval_maps(cfg4, 8), max_length=4)
    assert four.verdict == "proven stable" and four.upper < 0.1
    rng = np.random.default_rng(5)
    arrivals, k = set(), 0
    while k < 60:
        arrivals.add(k)
        k += int(rng.integers(1, 10))                # gaps of up to 8 losses
    xs = run_pattern(cfg4, arrivals, 60, (1.0, 1.0))
    assert np.linalg.norm(xs[-1]) < 1e-6


def test_the_command_prints_a_line_per_d_and_writes_the_json(tmp_path, capsys):
    from cosim.cli import main
    code = main(["stability", "unstable", "--set", "plant.model=exact", "--horizon", "2",
                 "--max-dropouts", "0", "4", "--max-length", "4", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0 and "D = 0" in out and "D = 4" in out and "proven unstable" in out
    rows = json.loads((tmp_path / "stability_dropouts.json").read_text())["rows"]
    assert [r["max_dropouts"] for r in rows] == [0, 4] and rows[0]["verdict"] == "proven stable"
    assert main(["stability", "--method", "l1", "--max-dropouts", "1"]) == 2
    assert main(["stability", "--set", "control.delay_compensation=fixed", "--max-dropouts", "1"]) == 2
    assert "assume ideal timing" in capsys.readouterr().err
