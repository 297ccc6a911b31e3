"""The delayed L2 loop map (cosim/studies/stability/delay.py) against brute-force simulation.

The simulation is the real loop (cosim.loop.run on the exact plant) with the delay made by the
controller's compute time over the ideal channel (θ̂ = θ exactly, no codec), a zero reference and a
nonzero x(0): then x[k] of the run must follow z[k+1] = F z[k] from z[0] = (x(0), 0), to rounding.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import resolve, run
from cosim.cli import main as cli
from cosim.studies.stability.delay import DelayedL2LoopMap, largest_stable_delay
from cosim.studies.stability.l2 import L2LoopMap

T = 2 * math.pi
L = 800
TAU = T / L
X0 = [1.0, -0.5]


def simulate(j, compensated, window="action", rule="hold", mu2=5e-4, periods=30):
    over = {"plant.model": "exact", "channel.enabled": False, "control.method": "l2", "control.mu2": mu2,
            "reference.sin": [], "reference.cos": [], "plant.x0": X0, "sim.periods": periods,
            "sim.divergence_bound": 1e300, "channel.dropout": rule, "control.delay_window": window,
            # just under jτ, so the arrival (= the compute time) rounds up to knot j
            "control.compute_s": j * TAU * (1 - 1e-12)}
    if compensated:
        over.update({"control.delay_compensation": "fixed", "control.delay_s": j * TAU})
    cfg = resolve(overrides=over)
    return cfg, run(cfg)


@pytest.mark.parametrize("j, compensated, window, rule", [
    (0, False, "action", "hold"), (3, False, "action", "hold"), (3, True, "action", "hold"),
    (40, True, "action", "hold"), (40, True, "period", "hold"), (200, False, "action", "zero"),
    (200, True, "period", "last_value"), (517, True, "action", "last_value"), (750, False, "action", "hold"),
])
def test_F_matches_brute_force_simulation(j, compensated, window, rule):
    cfg, res = simulate(j, compensated, window, rule)
    assert [t[3] for t in res.timing] == [j * TAU] * res.periods          # the delay we meant
    loop = DelayedL2LoopMap(cfg)
    F = loop.F(cfg["control.mu2"], j, compensated)
    z = np.r_[X0, np.zeros(cfg.n_coeffs)]
    for k in range(res.periods):
        # relative to the state, floored at 1e-6 ‖x(0)‖: a fast-decaying loop reaches 1e-19, where the two
        # routes' rounding of the first periods (~1e-16 ‖x(0)‖) dominates
        scale = max(np.linalg.norm(z[:2]), 1e-6 * np.linalg.norm(X0))
        assert np.linalg.norm(res.x[k] - z[:2]) <= 1e-9 * scale, k
        z = F @ z
    rho = loop.spectral_radius(cfg["control.mu2"], j, compensated)
    growth = np.linalg.norm(res.x[-1]) / np.linalg.norm(res.x[len(res.x) // 2])
    assert (growth > 1) == (rho > 1)                                         # the verdict agrees


def test_zero_delay_is_the_undelayed_L2_map():
    cfg = resolve(overrides={"plant.model": "exact"})
    loop = DelayedL2LoopMap(cfg)
    for mu2 in (4e-4, 5e-4, 1e-2):
        ref = L2LoopMap(cfg).spectral_radius(mu2)
        assert loop.spectral_radius(mu2, 0, False) == pytest.approx(ref, rel=1e-12)
        assert loop.spectral_radius(mu2, 0, True) == pytest.approx(ref, rel=1e-12)


def test_largest_stable_delay():
    d = np.array([0.0, 1.0, 2.0, 3.0])
    assert largest_stable_delay(d, np.array([0.5, 0.9, 1.2, 0.8])) == 1.0
    assert largest_stable_delay(d, np.array([0.5, 0.9, 0.2, 0.8])) == 3.0
    assert largest_stable_delay(d, np.array([1.5, 0.9, 0.2, 0.8])) is None


def test_cli_reports_the_stable_delay(tmp_path, capsys):
    assert cli(["stability", "--set", "plant.model=exact", "sim.steps_per_period=80", "--delay",
                "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "delay, uncompensated" in out and "stable at every knot 0–80" in out and "of the 81 knots in" in out
    rows = (tmp_path / "stability_delay.csv").read_text().splitlines()
    assert rows[0] == "mu2,delay_s,rho_uncompensated,rho_compensated" and len(rows) > 100
    assert (tmp_path / "stability_delay.png").stat().st_size > 10_000


def test_the_stable_set_is_its_intervals_of_knots():
    from cosim.studies.stability.delay import stable_intervals
    knots = np.arange(10)
    rho = np.array([0.9, 0.95, 1.1, 1.2, 0.99, 1.0, 0.5, 0.6, 0.7, 2.0])
    assert stable_intervals(knots, rho) == [(0, 1), (4, 4), (6, 8)]
    assert stable_intervals(knots, np.full(10, 1.5)) == []


def test_the_printed_delays_switch_at_the_stable_knots():
    """Every d in the printed range of knots lo..hi, rounded towards the inside, switches (the first knot at or
    after d) at a knot in lo..hi — also the printed ends themselves."""
    import random
    from cosim.model.delay import switch_knot
    from cosim.studies.stability.delay import delay_range
    rnd = random.Random(0)
    for _ in range(2000):
        L = rnd.choice((10, 40, 800, 1000, 5000))
        step = rnd.choice((2 * np.pi, 1.0, 0.1)) / L
        lo = rnd.randrange(L + 1)
        hi = rnd.randrange(lo, L + 1)
        d_lo, d_hi = delay_range(lo, hi, step)
        for d in (d_lo, d_hi, 0.5 * (d_lo + d_hi)):
            if lo == 0 and d == 0.0 or d_lo <= d <= d_hi:
                assert lo <= switch_knot(d, step, L) <= hi, (L, step, lo, hi, d)


def test_cosim_stability_delay_names_every_stable_interval(capsys):
    """The paper's L2 loop at μ₂ = 5e-4 (ρ is at least 4e-4 away from 1 at every knot, so the sets do not
    depend on the rounding): uncompensated, stable up to knot 722 (d ≤ 5.67057 s — the next knot, 723, is not)
    and in two pockets; compensated, on 345 of the 801 knots in 103 intervals — not "at d = 0 only"."""
    from cosim.cli import main
    assert main(["stability", "--set", "plant.model=exact", "--delay"]) == 0
    out = capsys.readouterr().out
    assert ("stable on 733 of the 801 knots in 3 intervals: knots 0–722 (d ≤ 5.67057 s), knots 731–735 "
            "(5.73341 ≤ d ≤ 5.77267 s), knots 796–800 (6.24392 ≤ d ≤ 6.28318 s); unstable on the others") in out
    assert "stable on 345 of the 801 knots in 103 intervals: knot 0 (d = 0), knots 3–5 (0.01571 ≤ d ≤ 0.03926 s)" in out
    assert "d = 0 only" not in out
