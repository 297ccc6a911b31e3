"""The verdict tells the truth about control: the open loop on the same plant path, and a growing error."""
import numpy as np
import pytest

from cosim.config import resolve
from cosim.loop import run
from cosim.verdict import GROWTH, MIN_PERIODS, growth, judge

EXACT = {"plant.model": "exact", "channel.enabled": False, "sim.periods": 24}


def test_growth_of_the_error_by_quarters():
    assert growth([1.0] * (MIN_PERIODS - 1)) is None
    assert growth([9.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]) == 1.0          # a start-up transient is not growth
    rising = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 5.0, 5.0]                       # quarters: 1 | 1 | 2 | 5
    assert growth(rising) == pytest.approx(5.0)
    verdict, message, _ = judge(rising, None, 1.0)
    assert GROWTH < 5.0 and verdict == "poor" and "the error grows" in message and "periods 6–7" in message


def test_the_paper_loop_is_ok_and_far_better_than_the_open_loop():
    res = run(resolve(overrides=EXACT))
    facts = res.extra["control"]
    # u = 0 from x0 = 0 on a stable plant: y = 0, so the open loop's error is r itself, RMS 1 for
    # sin 10t + cos 5t over whole periods (Simpson's rule integrates these harmonics to ~1e-9 at L = 800)
    assert res.verdict == "ok" and facts["open_loop_rms"] == pytest.approx(1.0, abs=1e-6)
    assert facts["rms"] == res.rms < 0.15 * facts["open_loop_rms"]      # 0.111 over 24 periods
    assert res.summary()["control"]["error_growth"] < 1.0


def test_a_controller_that_sends_nothing_is_poor():
    """μ so large that FISTA's every θ[k] is 0: the closed loop is the open loop, not better than it."""
    res = run(resolve(overrides={**EXACT, "control.mu": 1e9}))
    assert res.periods == 24 and all(n == 0 for n in res.nonzeros)
    assert res.verdict == "poor" and "not better than the open loop" in res.message
    assert res.summary()["verdict"] == "poor"


def test_an_error_that_grows_within_the_bound_is_poor():
    """The L2 loop at μ₂ = 0.0003 is unstable (ρ(F(μ₂)) > 1; it crosses 1 at μ₂ ≈ 0.00049 on the open grid,
    `cosim stability`); with the divergence bound out of reach its error grows for the whole run."""
    from cosim.studies.stability import L2LoopMap
    cfg = resolve(overrides={**EXACT, "control.method": "l2", "control.mu2": 0.0003,
                             "sim.divergence_bound": 1e300, "sim.periods": 30})
    assert L2LoopMap(cfg).spectral_radius(0.0003) > 1.0
    res = run(cfg)
    assert res.periods == 30 and np.all(np.isfinite(res.error_sq))
    assert res.verdict == "poor" and "the error grows" in res.message
    assert "not better than the open loop" in res.message          # RMS 1197 against 1


def test_open_loop_check_can_be_turned_off():
    res = run(resolve(overrides={**EXACT, "control.mu": 1e9, "sim.open_loop": False}))
    assert res.verdict == "ok" and "open_loop_rms" not in res.extra["control"]
