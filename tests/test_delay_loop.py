"""The link's time acts on the plant (cosim/plant/actuator.py, cosim/network, cosim/loop.py).

Checked here: the FMU paths against the exact path under delay (same switch knots, 1e-8 as without
delay); the actuator's switch and pre-arrival rules on the step program; the controller's delayed model
predicts the plant exactly when its estimate is right; the timing columns; bad delay settings stop before
anything is written.
"""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cosim import resolve, run
from cosim.cli import main as cli
from cosim.config import ConfigError
from cosim.control.controller import ControlSettings, Controller
from cosim.model.basis import Basis, sample_times
from cosim.model.dac import Dac
from cosim.model.lti import PeriodModel, paper_plant
from cosim.plant.actuator import Actuator
from cosim.plant.exact import ExactPlant

T = 2 * math.pi
FMU_RTOL = 1e-8          # as tests/test_loop.py: the two paths differ by rounding only


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


# -- the actuator ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rule", ["hold", "last_value", "zero"])
@pytest.mark.parametrize("dac_kind", ["zoh", "foh"])
def test_actuator_plays_the_rule_then_switches_at_the_knot(rule, dac_kind):
    L = 16
    dac = Dac(Basis(T, 3, "real"), dac_kind, L)
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=7), rng.normal(size=7)
    act = Actuator(dac, rule)
    first = act.program(a, 0.0)                        # arrives at kT: the whole period
    assert first.switch == 0 and act.actuation_delay_s == 0.0
    tau = T / L
    u = act.program(b, 4.3 * tau)                      # arrives between knots 4 and 5: switch at 5
    assert u.switch == 5 and act.actuation_delay_s == pytest.approx(5 * tau)
    full_b = dac.segments(b)
    pre = {"hold": a, "zero": np.zeros(7),
           "last_value": np.r_[math.sqrt(T) * dac.input_at(a, np.array([T]))[0], np.zeros(6)]}[rule]
    full_pre = dac.segments(pre)
    np.testing.assert_allclose(u.values[:5], full_pre[0][:5], atol=1e-14)
    np.testing.assert_allclose(u.values[5:], full_b[0][5:], atol=1e-14)
    np.testing.assert_allclose(u.slopes[:5], full_pre[1][:5], atol=1e-14)
    nothing = act.program(None, None)                  # lost: the rule plays all period, from θ̂ = b
    assert act.actuation_delay_s is None
    expect = {"hold": b, "zero": np.zeros(7),
              "last_value": np.r_[math.sqrt(T) * dac.input_at(b, np.array([T]))[0], np.zeros(6)]}[rule]
    np.testing.assert_allclose(nothing.theta_real, expect, atol=1e-14)


def test_arrival_after_the_last_knot_plays_nothing_of_it():
    dac = Dac(Basis(T, 2, "real"), "foh", 8)
    act = Actuator(dac)
    act.program(np.ones(5), 0.0)
    u = act.program(np.full(5, 2.0), T - 1e-6)
    assert u.switch == 8 and np.allclose(u.values, dac.segments(np.ones(5))[0])


# -- the plant paths under delay ---------------------------------------------------------------------------
DELAYED = {"channel.delay_s": 0.3, "channel.jitter_s": 0.05, "channel.rate_bps": 4000.0}


def test_fmu_cs_matches_exact_under_delay():
    fmu = run(resolve(overrides={"plant.model": "fmu", **DELAYED}))
    ex = run(resolve(overrides={"plant.model": "exact", **DELAYED}))
    assert fmu.verdict == ex.verdict == "ok" and fmu.periods == 101
    delays = [t[3] for t in ex.timing]
    assert [t[3] for t in fmu.timing] == delays and min(delays) > 0.3      # every switch late, same knots
    assert rel(fmu.x_final, ex.x_final) < FMU_RTOL
    assert fmu.rms == pytest.approx(ex.rms, rel=FMU_RTOL)
    np.testing.assert_allclose(fmu.error_sq, ex.error_sq, rtol=FMU_RTOL, atol=0)
    # and the delay changed the run (the comparison above is not the zero-delay one again)
    assert abs(ex.rms - run(resolve(overrides={"plant.model": "exact"})).rms) > 1e-3


@pytest.mark.parametrize("rule", ["hold", "last_value", "zero"])
def test_fmu_me_ideal_dac_matches_exact_under_delay(rule):
    ov = {"sim.periods": 3, "sim.steps_per_period": 100, "dac.kind": "ideal", "channel.delay_s": 1.3,
          "channel.dropout": rule, "channel.value_coding": "float32"}
    me = run(resolve(overrides={"plant.model": "fmu", "plant.interface": "me", **ov}), keep="traces")
    ex = run(resolve(overrides={"plant.model": "exact", **ov}), keep="traces")
    assert me.verdict == ex.verdict == "ok"
    tol = 10 * 3 * 100 * 1e-10 + 1e-12             # as test_fmu_model_exchange_matches_exact
    assert rel(me.x_final, ex.x_final) < tol
    for k in range(3):
        assert np.max(np.abs(me.traces[k].y - ex.traces[k].y)) < tol * np.max(np.abs(ex.traces[k].y))
        j = round(ex.timing[k][3] / (T / 100))
        assert j == 21                              # 1.3 s = 20.7 τ: the knot after it
        if k:                                       # the switch is visible in u: its two limits at knot j
            assert ex.traces[k].u_left[j] != pytest.approx(ex.traces[k].u[j], abs=1e-3)


# -- the controller's delayed model ------------------------------------------------------------------------
@pytest.mark.parametrize("window", ["period", "action"])
@pytest.mark.parametrize("method", ["l1", "l2"])
def test_delayed_model_predicts_the_plant(window, method):
    """With d̂ = the real delay, the rows the controller fits (R θ + Hx x + known θ_pre) are the plant's
    outputs at the grid points it fits them on: period k after d, and for 'action' period k+1 before d."""
    M, L = 2, 8
    dac = Dac(Basis(T, M, "real"), "foh", L)
    plant = paper_plant()
    settings = ControlSettings(method=method, samples=5, grid="closed", cost_scale="sum", mu=1e-3, mu2=1e-3,
                               iterations=50, delay_compensation="fixed", delay_s=3 * T / L, delay_window=window)
    ctrl = Controller(PeriodModel(plant, dac), settings, lambda t: np.sin(np.asarray(t)), seed=0)
    times = sample_times(T, 2 * M + 1, "closed")          # t_n = nT/4: knots 0, 2, 4, 6, 8
    exact = ExactPlant(plant, dac, np.array([0.3, -0.2]))
    act = Actuator(dac)
    theta_pre = np.random.default_rng(3).normal(size=5)
    act.program(theta_pre, 0.0)
    ctrl.theta_sent = theta_pre.copy()
    exact.advance(0, act.program(theta_pre, 0.0))
    x = exact.state()
    theta = ctrl.step(1, x)
    maps = ctrl.delay.maps(3)
    predicted = maps.R @ theta + maps.Hx @ x + maps.known @ theta_pre
    y1 = exact.advance(1, act.program(theta, 3 * T / L)).y          # θ[1] from knot 3 on
    y2 = exact.advance(2, act.program(np.zeros(5), 3 * T / L)).y    # θ[1] plays on until knot 3 of k = 2
    knots = (times / (T / L)).round().astype(int)
    actual = np.where(maps.next_period, y2[knots], y1[knots])
    np.testing.assert_allclose(predicted, actual, rtol=0, atol=1e-12 * np.max(np.abs(actual)))
    assert maps.next_period.any() == (window == "action")


# -- reporting and bad input -------------------------------------------------------------------------------
def test_timing_reaches_periods_csv_and_summary(tmp_path):
    out = tmp_path / "run"
    assert cli(["run", "--set", "plant.model=exact", "sim.periods=12", "channel.rate_bps=2000", "--out",
                str(out), "--quiet", "--no-rerun"]) == 0
    rows = list(csv.DictReader((out / "periods.csv").open()))
    tx = (float(rows[0]["arrival_s"]))
    assert 0.2 < tx < T and float(rows[0]["actuation_delay_s"]) >= tx
    assert all(float(r["actuation_delay_s"]) > 0 for r in rows)
    s = json.loads((out / "summary.json").read_text())
    assert s["timing"]["periods_delayed"] == 12 and s["timing"]["actuation_delay_s"]["max"] < T


@pytest.mark.parametrize("key, value, words", [
    ("control.delay_s", -0.1, "≥ 0"), ("control.delay_s", 7.0, "[0, T"), ("channel.dropout", "continue", "one of"),
    ("control.compute_s", "slow", "measured"), ("control.compute_s", 6.5, "within its period"),
    ("control.delay_compensation", "always", "one of"), ("control.delay_quantile", 1.5, "probability"),
    ("channel.deadline_s", -1, "≥ 0"),
])
def test_bad_delay_settings_stop_before_anything_is_written(tmp_path, capsys, key, value, words):
    out = tmp_path / "run"
    assert cli(["run", "--set", f"{key}={json.dumps(value)}", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert key in err and words in err
    assert not out.exists()


def test_compensation_needs_the_plant_model():
    with pytest.raises(ConfigError, match="plant.model_source"):
        resolve(overrides={"control.delay_compensation": "fixed", "plant.model_source": "identify"})


def test_recording_marks_the_delayed_switches(tmp_path):
    from cosim.assemble import make_channel
    from cosim.record.readback import read_back
    from cosim.record.recorder import Recorder
    cfg = resolve(overrides={"plant.model": "exact", "sim.periods": 6, "channel.delay_s": 0.4})
    ch = make_channel(cfg)
    with Recorder(tmp_path / "run.rrd", cfg, channel=ch, strict=True) as rec:
        res = run(cfg, channel=ch, on_period=rec.period)
        rec.finish(res, ch)
    rb = read_back(tmp_path / "run.rrd")
    assert rb["entities"]["signals/switch"]["rows"] == 6
    assert rb["entities"]["signals/u_left"]["rows"] == 6      # FOH: u jumps at the switch knot only
    assert rb["entities"]["metrics/actuation_delay_s"]["rows"] == 6


def test_a_slow_link_costs_tracking_and_compensation_wins_where_the_study_shows_it():
    """At 2000 bit/s the serialisation (≈ 0.33 s) raises the RMS for every seed.  Compensation (measured,
    action window) lowers it for all five seeds at 4000 bit/s — docs/delays.md shows that, and also that at
    2000 bit/s it does not hold for every seed, so the direction is asserted at 4000 only."""
    base = {"plant.model": "exact"}
    for seed in range(5):
        ideal = run(resolve(overrides={**base, "sim.seed": seed})).rms
        slow = run(resolve(overrides={**base, "sim.seed": seed, "channel.rate_bps": 2000})).rms
        assert slow > ideal * 1.05, seed
        plain = run(resolve(overrides={**base, "sim.seed": seed, "channel.rate_bps": 4000})).rms
        comp = run(resolve(overrides={**base, "sim.seed": seed, "channel.rate_bps": 4000,
                                      "control.delay_compensation": "measured"})).rms
        assert comp < plain, seed


def test_hil_refuses_measured_compensation(tmp_path, capsys):
    assert cli(["hil", "--set", "control.delay_compensation=measured", "--out", str(tmp_path / "h")]) == 2
    assert "control.delay_compensation" in capsys.readouterr().err and not (tmp_path / "h").exists()


@pytest.mark.parametrize("extra,lost", [(0.0, 0), (1e-6, 101)])
def test_a_delay_of_one_period_arrives_at_the_last_knot_in_every_period(extra, lost):
    """d = T: θ̂[k] arrives at kT + T, the deadline, whichever way the float sums kT + T and (k+1)T round
    (before: 7 of these 101 periods, 35 of the study's 505, counted lost); d = T + 1 µs is late every time."""
    from cosim.assemble import make_channel
    cfg = resolve(overrides={"plant.model": "exact", "channel.delay_s": T + extra, "channel.value_coding": "float32"})
    ch = make_channel(cfg)
    res = run(cfg, channel=ch)
    assert sum(t.actuation_delay_s is None for t in res.timing) == lost
    assert sum(p.status != "applied" for p in ch.periods) == lost
    if not lost:
        assert {round(t.actuation_delay_s / (T / 800)) for t in res.timing} == {800}
