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


def test_not_clearly_better_than_the_open_loop():
    """RMS is linear in the scale of ‖e‖: 0.95 of the open loop's RMS is poor, 0.85 is ok (CLEARLY = 0.9)."""
    from cosim.verdict import CLEARLY
    opened = [1.0] * 4
    assert judge([0.95 ** 2] * 4, opened, 1.0)[0] == "poor" and CLEARLY == 0.9
    verdict, message, facts = judge([0.85 ** 2] * 4, opened, 1.0)
    assert verdict == "ok" and message == "" and facts["open_loop_rms"] == pytest.approx(1.0)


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
    assert res.verdict == "poor" and "not clearly better than the open loop" in res.message
    assert res.summary()["verdict"] == "poor"


def test_an_error_that_grows_within_the_bound_is_poor():
    """The L2 loop at μ₂ = 0.0003 is unstable (ρ(F(μ₂)) > 1; it crosses 1 at μ₂ ≈ 0.00049 on the open grid,
    `cosim stability`); with the divergence bound out of reach its error grows for the whole run."""
    from cosim.studies.stability.l2 import L2LoopMap
    cfg = resolve(overrides={**EXACT, "control.method": "l2", "control.mu2": 0.0003,
                             "sim.divergence_bound": 1e300, "sim.periods": 30})
    assert L2LoopMap(cfg).spectral_radius(0.0003) > 1.0
    res = run(cfg)
    assert res.periods == 30 and np.all(np.isfinite(res.error_sq))
    assert res.verdict == "poor" and "the error grows" in res.message
    assert "not clearly better than the open loop" in res.message          # RMS 1197 against 1


def test_open_loop_check_can_be_turned_off():
    """Without the open loop, a loop that sends nothing is still judged against the reference itself."""
    res = run(resolve(overrides={**EXACT, "control.mu": 1e9, "sim.open_loop": False}))
    assert "open_loop_rms" not in res.extra["control"]
    assert res.verdict == "poor" and "not clearly below the reference's own RMS" in res.message


def test_a_loop_that_does_not_track_is_poor_even_when_its_open_loop_drifts_away():
    """The issue's drivetrain: 31.7× better than an open loop that drifts, while every period's error is
    about the reference's own size: poor, by the reference, overall and period by period."""
    ref = [2 * np.pi] * 40                               # ‖r_k‖² of sin 10t + cos 5t over a period of 2π
    err = [0.95 * v for v in ref]                        # ‖e_k‖ ≈ 0.97 ‖r_k‖ in every period
    verdict, why, facts = judge(err, [1000.0 * v for v in ref], 2 * np.pi, ref)
    assert verdict == "poor" and "reference's own RMS" in why
    assert facts["reference_rms"] == pytest.approx(1.0) and facts["periods_not_tracking"] == 30
    # overall below the reference (a good start), but most periods after the first quarter do not track
    late = [0.0] * 16 + [0.95 * v for v in ref[16:]]
    verdict, why, facts = judge(late, [1000.0 * v for v in ref], 2 * np.pi, ref)
    assert verdict == "poor" and "in 24 of the 30 periods after the first quarter" in why
    # a tracking loop passes, and a zero reference (regulation) leaves the judgement to the open loop
    assert judge([0.01 * v for v in ref], [v for v in ref], 2 * np.pi, ref)[0] == "ok"
    assert judge([0.5] * 40, [50.0] * 40, 2 * np.pi, [0.0] * 40)[0] == "ok"


def test_the_verdict_words_in_the_readme_are_the_code_s_thresholds():
    from pathlib import Path
    from cosim.verdict import CLEARLY
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text().split())
    assert f"its RMS is not {round((1 - CLEARLY) * 100)} % below the open loop's" in readme
    assert f"above {GROWTH:g}× the second quarter's" in readme


def test_runs_of_one_plant_share_one_open_loop():
    """The open loop depends on plant, DAC, grid and r — not on the controller or seed — so a study's runs
    compute it once; a different initial state is a different open loop."""
    from cosim import open_loop_cache
    open_loop_cache._MEMORY.clear()
    a = run(resolve(overrides={**EXACT, "control.mu": 0.002}))
    b = run(resolve(overrides={**EXACT, "control.mu": 0.02, "sim.seed": 3}))
    assert len(open_loop_cache._MEMORY) == 1
    assert a.extra["control"]["open_loop_rms"] == b.extra["control"]["open_loop_rms"]
    c = run(resolve(overrides={**EXACT, "plant.x0": [1.0, 0.0]}))
    assert len(open_loop_cache._MEMORY) == 2 and c.extra["control"]["open_loop_rms"] != a.extra["control"]["open_loop_rms"]


# the two-mass plant of tests.plant.exported_fmus (y = p2): 10 FISTA iterations stop far from the optimum on it
TWO_MASS = {"plant.model": "exact", "plant.A": [[0.0, 1.0, 0.0, 0.0], [-40.0, -1.4, 40.0, 0.4], [0.0, 0.0, 0.0, 1.0],
                                                [80.0, 0.8, -80.0, -1.8]],
            "plant.b": [0.0, 1.0, 0.0, 0.0], "plant.c": [0.0, 0.0, 1.0, 0.0], "plant.x0": [0.0] * 4,
            "sim.periods": 20}


def test_a_poor_l1_run_names_fistas_gap_and_the_iterations_that_close_it():
    """The hint is measured on the controller's own problem, and following it makes the loop track."""
    poor = run(resolve("paper", overrides=TWO_MASS))
    assert poor.verdict == "poor"
    d = poor.extra["control"]["l1_problem"]
    assert d["gap"] > 0.1 and d["iterations_needed"] > 10
    assert f"control.iterations = {d['iterations_needed']} brings it within 1 %" in poor.message
    fixed = run(resolve("paper", overrides={**TWO_MASS, "control.iterations": d["iterations_needed"]}))
    assert fixed.verdict == "ok" and fixed.rms < 0.5 * poor.rms


def test_theta_zero_throughout_names_mu_max_and_below_it_coefficients_pass():
    """μ ≥ μ_max = ‖2Φᵀα‖ (dual norm) makes θ = 0 optimal: the hint says μ_max, and μ_max / 10 lets θ through."""
    poor = run(resolve("paper", overrides={"plant.model": "exact", "sim.periods": 20, "control.mu": 50.0}))
    assert poor.verdict == "poor" and not any(poor.nonzeros)
    mu_max = poor.extra["control"]["l1_problem"]["mu_max"]
    assert mu_max < 50.0 and "μ_max" in poor.message
    below = run(resolve("paper", overrides={"plant.model": "exact", "sim.periods": 20, "control.mu": mu_max / 10}))
    assert any(below.nonzeros)


def test_mu_max_is_where_zero_stops_being_the_solution():
    """The dual-norm threshold against FISTA itself, real and complex groups: just above μ_max θ* = 0, below not."""
    from cosim.control.diagnosis import dual_norm
    from cosim.control.fista import fista, lipschitz
    rng = np.random.default_rng(3)
    Phi, alpha = rng.standard_normal((12, 9)), rng.standard_normal(12)
    for groups in ("real", "complex"):
        mu_max = dual_norm(2 * Phi.T @ alpha, groups)
        L = lipschitz(Phi)
        assert not np.any(fista(Phi, alpha, 1.001 * mu_max, 3000, L, groups=groups))
        assert np.any(fista(Phi, alpha, 0.99 * mu_max, 3000, L, groups=groups))


def test_the_open_loop_is_cached_on_disk_and_the_verdict_is_the_same(tmp_path, monkeypatch):
    """A second run of a configuration takes its open loop from the disk (cosim.open_loop_cache) and is judged the
    same to the bit; the key follows the plant and the FMU's bytes, not the controller; an entry serves shorter
    runs; a corrupt entry is computed again."""
    from cosim import open_loop_cache, verdict
    from cosim.assemble import build_plant_model, plant_fmu_path
    import shutil
    from pathlib import Path
    monkeypatch.setenv("COSIM_OPEN_LOOP_CACHE", str(tmp_path / "cache"))
    base = {"sim.periods": 12}
    cfg = resolve("paper", overrides=base)
    open_loop_cache._MEMORY.clear()
    first = run(cfg)
    entries = list((tmp_path / "cache").glob("*.json"))
    assert len(entries) == 1
    open_loop_cache._MEMORY.clear()                  # not this process's memory: the disk
    calls = []
    monkeypatch.setattr(verdict, "open_loop", lambda *a, **k: calls.append(a) or [])
    again = run(cfg)
    assert not calls and again.verdict == first.verdict and again.message == first.message
    assert again.extra["control"] == first.extra["control"]
    plant_ss = build_plant_model(cfg)[0]
    name = open_loop_cache.key(cfg, plant_fmu_path(cfg, plant_ss))
    assert name == entries[0].stem
    assert open_loop_cache.key(cfg.replace(**{"control.mu": 0.01}), plant_fmu_path(cfg, plant_ss)) == name
    assert open_loop_cache.key(cfg.replace(**{"plant.x0": [0.1, 0.0]}), plant_fmu_path(cfg, plant_ss)) != name
    built = plant_fmu_path(cfg, plant_ss)
    copy = tmp_path / "copy.fmu"                     # the same bytes elsewhere: the same entry
    shutil.copy(built, copy)
    assert open_loop_cache.key(cfg, copy) == name
    copy.write_bytes(Path(built).read_bytes() + b"\0")
    assert open_loop_cache.key(cfg, copy) != name
    # as plant.fmu the built-in plant's file runs without (A, b, c, d, x0) set: not the same open loop
    assert open_loop_cache.key(cfg.replace(**{"plant.fmu": str(built)}), built) != name
    assert open_loop_cache.load(name, 5) == open_loop_cache.load(name, 12)[:5] and open_loop_cache.load(name, 13) is None
    open_loop_cache._MEMORY.clear()                  # the disk's entry again, not this process's memory
    entries[0].write_text("{not json")
    assert open_loop_cache.load(name, 12) is None
    monkeypatch.setenv("COSIM_OPEN_LOOP_CACHE", "off")
    assert open_loop_cache.cache_dir() is None and open_loop_cache.load(name, 12) is None
