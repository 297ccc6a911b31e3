"""The rerun recorder: what lands in run.rrd, read back with rerun.chunk.RrdReader (strict mode on)."""
from __future__ import annotations


import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from cosim.config import resolve
from cosim.assemble import make_channel
from cosim.loop import run
from cosim.record.blueprint import blueprint
from cosim.record.metadata import config_toml
from cosim.record.readback import read_back
from cosim.record.recorder import Recorder

PERIODS = 12
SIGNALS = ("signals/y", "signals/r", "signals/u", "signals/e")
PER_PERIOD = ("coefficients/theta", "coefficients/theta_hat", "metrics/nonzeros", "metrics/groups",
              "metrics/error_db", "metrics/controller_us", "link/frame_bytes", "link/wire_bits", "link/payload_bits")


@pytest.fixture(autouse=True)
def strict():
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


def record(tmp_path, name="run.rrd", with_channel=True, **overrides):
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": PERIODS, **overrides})
    channel = make_channel(cfg) if with_channel else None
    rec = Recorder(tmp_path / name, cfg, strict=True, channel=channel)
    result = run(cfg, channel=channel, on_period=rec.period)
    rec.finish(result, channel)
    return cfg, rec, result, read_back(tmp_path / name)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    return record(tmp_path_factory.mktemp("rec"))


def column(path, entity, component):
    """(index values of ``sim_time``/``period``, component values) of every row of one entity."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        index = "period" if "period" in batch.schema.names else "sim_time"
        idx = batch.column(index).cast(pa.int64()).to_pylist()       # sim_time: nanoseconds
        vals = batch.column(component).to_pylist()
        rows += list(zip(idx, vals))
    rows.sort(key=lambda r: r[0])
    return rows


def test_entities_timelines_and_blueprint(paper_run):
    cfg, rec, result, rb = paper_run
    assert result.verdict == "ok" and result.periods == PERIODS
    assert rb["application_id"] == "cosim-ncs" and rb["recording_id"] == rec.recording_id
    assert rb["blueprint"] and rb["footer"]
    assert {"sim_time", "period"} <= set(rb["timelines"])
    for e in (*SIGNALS, *PER_PERIOD, "signals/events", "link/events", "run/config", "run/metadata",
              "run/summary", "run/log"):
        assert e in rb["entities"], e


def test_row_counts(paper_run):
    cfg, rec, result, rb = paper_run
    L = cfg["sim.steps_per_period"]
    for e in SIGNALS:
        assert rb["entities"][e]["rows"] == PERIODS * (L + 1), e
        assert rb["entities"][e]["timelines"] == ["sim_time"]
    for e in PER_PERIOD:                      # one row per period, on both timelines
        assert rb["entities"][e]["rows"] == PERIODS, e
        assert rb["entities"][e]["timelines"] == ["period", "sim_time"], e
    assert rb["entities"]["link/events"]["rows"] == 1       # the link description; ideal link: no events
    assert rec.bulk_bars                                     # the bulk BarChart path was used


def test_signal_and_bar_values_round_trip(paper_run, tmp_path):
    cfg, rec, result, rb = paper_run
    path = rb["path"]
    y = column(path, "signals/y", "Scalars:scalars")
    k = 5
    t_s = np.array([r[0] for r in y]) / 1e9
    np.testing.assert_allclose(t_s, result.time_grid(), atol=1e-9)
    got = np.array([r[1][0] for r in y])       # y is continuous: equal times (period ends) hold equal values
    np.testing.assert_allclose(got, np.concatenate([tr.y for tr in result.traces]), rtol=1e-12, atol=1e-12)
    bars = column(path, "coefficients/theta", "BarChart:values")
    assert [b[0] for b in bars] == list(range(PERIODS))
    vals = np.array(bars[k][1][0]["buffer"])
    assert bars[k][1][0]["shape"] == [cfg.n_coeffs]
    np.testing.assert_allclose(vals, np.abs(result.theta[k]))
    nz = column(path, "metrics/nonzeros", "Scalars:scalars")
    assert [v[1][0] for v in nz] == result.nonzeros


def test_metadata_and_summary(paper_run):
    cfg, rec, result, rb = paper_run
    texts = rb["texts"]
    assert "[control]" in texts["run/config"] and "mu = " in texts["run/config"]
    meta = texts["run/metadata"]
    for word in ("seed", "cosim-ncs", "fmpy", "numpy", "rerun-sdk", rec.recording_id):
        assert word in meta, word
    assert "verdict: **ok**" in texts["run/summary"]
    assert "verdict ok" in texts["run/log"]


def test_config_toml_parses_back():
    import tomllib
    cfg = resolve("paper")
    parsed = tomllib.loads(config_toml(cfg))
    assert parsed["control"]["mu"] == cfg["control.mu"]
    assert parsed["plant"]["A"] == cfg["plant.A"]


def test_blueprint_builds():
    assert isinstance(blueprint(), rr.blueprint.Blueprint)


def test_unstable_run_keeps_completed_periods(tmp_path):
    cfg, rec, result, rb = record(tmp_path, with_channel=False, **{
        "control.method": "l2", "control.mu2": 1e-5, "sim.periods": 101})
    assert result.verdict == "unstable" and 0 < result.periods < 101
    L = cfg["sim.steps_per_period"]
    assert rb["blueprint"] and rb["footer"]
    assert rb["entities"]["signals/y"]["rows"] == result.periods * (L + 1)
    assert rb["entities"]["coefficients/theta"]["rows"] == result.periods
    # link metrics come from result.extra when the recorder never saw the channel
    assert rb["entities"]["link/frame_bytes"]["rows"] == result.periods
    assert "verdict: **unstable**" in rb["texts"]["run/summary"]


def test_exception_mid_run_leaves_a_readable_file(tmp_path):
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 30})

    with pytest.raises(RuntimeError, match="simulated crash"):
        with Recorder(tmp_path / "crash.rrd", cfg, strict=True) as rec:
            def hook(k, result):
                rec.period(k, result)
                if k == 13:
                    raise RuntimeError("simulated crash")
            run(cfg, on_period=hook)
    rb = read_back(tmp_path / "crash.rrd")
    assert rb["entities"]["signals/y"]["rows"] == 14 * (cfg["sim.steps_per_period"] + 1)
    assert rb["entities"]["coefficients/theta_hat"]["rows"] == 14
    assert "aborted" in rb["texts"]["run/log"]


def test_link_events_on_a_lossy_link(tmp_path):
    cfg, rec, result, rb = record(tmp_path, **{"sim.periods": 20, "channel.loss": 0.2,
                                               "channel.rate_bps": 20000, "channel.deadline_s": 0.3})
    totals = result.extra["channel"]["frames"]
    bad = totals["late"] + totals["lost"] + totals["rejected"]
    dropouts = result.extra["channel"]["dropout_periods"]
    assert bad + dropouts > 0, "the seed should produce some losses"
    assert rec.n_events == bad + dropouts
    switches = sum(1 for t in result.timing if t[3])             # θ̂ took over after kT (rate 20 kbit/s)
    assert switches > 0 and rb["entities"]["signals/switch"]["rows"] == switches
    # + the link description at k = 0, + a line per delayed switch
    assert rb["entities"]["link/events"]["rows"] == rec.n_events + 1 + switches
    assert rb["entities"]["signals/events"]["rows"] == rec.n_events
