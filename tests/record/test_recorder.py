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
    result = run(cfg, channel=channel, on_period=rec.period, keep="traces")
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
    assert len(rec.signal_idx) == 401 and L == 800       # the default resolution: every 2nd point
    for e in SIGNALS:
        assert rb["entities"][e]["rows"] == PERIODS * len(rec.signal_idx), e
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
    L = cfg["sim.steps_per_period"]
    logged = np.concatenate([k * (L + 1) + rec.signal_idx for k in range(PERIODS)])
    np.testing.assert_allclose(t_s, result.time_grid()[logged], atol=1e-9)
    got = np.array([r[1][0] for r in y])       # y is continuous: equal times (period ends) hold equal values
    np.testing.assert_allclose(got, np.concatenate([tr.y[rec.signal_idx] for tr in result.traces]),
                               rtol=1e-12, atol=1e-12)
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
    assert rb["blueprint"] and rb["footer"]
    assert rb["entities"]["signals/y"]["rows"] == result.periods * len(rec.signal_idx)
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
    assert rb["entities"]["signals/y"]["rows"] == 14 * len(rec.signal_idx)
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


def test_signal_indices_stride_and_end():
    from cosim.record.recorder import signal_indices
    assert list(signal_indices(800, 400)) == list(range(0, 801, 2))
    assert list(signal_indices(800, 0)) == list(range(801))          # 0: every point
    assert list(signal_indices(9, 4)) == [0, 2, 4, 6, 8, 9]           # the period's end is always logged
    assert list(signal_indices(10, 1000)) == list(range(11))          # more points than L: all of them


def test_default_resolution_keeps_what_the_viewer_shows():
    """At the default (every 2nd point at L = 800), the polyline through the logged points stays within
    0.5 % of each signal's range in every period of the paper run (about 2 px on a 400 px plot); every
    4th point would not (the dense first periods carry harmonics up to m = 50)."""
    from cosim.assemble import reference_function
    from cosim.record.recorder import decimation_error, signal_indices
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 20})
    res = run(cfg, keep="traces")
    L, T = cfg["sim.steps_per_period"], cfg["sim.period"]
    t = np.arange(L + 1) * T / L
    ref = reference_function(cfg)

    def worst(idx):
        return max(decimation_error(sig, t, idx) for k, tr in enumerate(res.traces)
                   for sig in (tr.y, tr.u, tr.y - ref(k * T + t)))
    assert worst(signal_indices(L, cfg["record.points_per_period"])) < 5e-3
    assert worst(signal_indices(L, 200)) > 5e-3


def test_in_process_sink_writes_the_same_entities(tmp_path, paper_run):
    cfg, _, result, rb = paper_run
    channel = make_channel(cfg)
    rec = Recorder(tmp_path / "inproc.rrd", cfg, strict=True, channel=channel, process=False)
    rec.finish(run(cfg, channel=channel, on_period=rec.period), channel)
    mine = read_back(tmp_path / "inproc.rrd")
    assert mine["footer"] and rec.bulk_bars
    assert {e: v["rows"] for e, v in mine["entities"].items()} == {e: v["rows"] for e, v in rb["entities"].items()}


def test_killed_run_process_leaves_a_closed_file(tmp_path):
    """The writer process closes the file when the run's process dies outright (SIGKILL): footer and
    every batch that was sent."""
    import subprocess
    import sys
    script = f"""
import os, signal
from cosim.config import resolve
from cosim.loop import run
from cosim.record.recorder import Recorder
cfg = resolve("paper", overrides={{"plant.model": "exact", "sim.periods": 40}})
rec = Recorder({str(tmp_path / "killed.rrd")!r}, cfg, flush_every=10)
print(rec.sink.proc.pid, flush=True)
def hook(k, result):
    rec.period(k, result)
    if k == 24:
        assert rec.sink.handed_over(60)       # both batches in the pipe: what the kill cannot take back
        os.kill(os.getpid(), signal.SIGKILL)
run(cfg, on_period=hook)
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr
    import os
    import time
    writer = int(proc.stdout.split()[0])
    for _ in range(600):                       # the writer finishes on its own after the pipe ends
        try:
            os.kill(writer, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(writer, 9)
        pytest.fail("the writer process did not end after its run process was killed")
    rb = read_back(tmp_path / "killed.rrd")
    assert rb["footer"]
    assert rb["entities"]["coefficients/theta"]["rows"] == 20     # two batches of flush_every = 10 were sent


def test_writer_failure_is_reported_and_the_run_goes_on(tmp_path):
    from cosim.record.writer import RecordingError
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 12})
    (tmp_path / "is_a_dir.rrd").mkdir()
    rec = Recorder(tmp_path / "is_a_dir.rrd", cfg)
    res = run(cfg, on_period=rec.period)
    assert res.verdict == "ok" and res.periods == 12
    with pytest.raises(RecordingError, match="is_a_dir.rrd"):
        rec.finish(res)


def static_components(path, entity):
    """Component name → value of the static rows of one entity."""
    out = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            out.update({n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n})
    return out


def sdk_components(archetype):
    """Component name → value of an SDK archetype, as the file stores them."""
    return {str(b.component_descriptor()): b.as_arrow_array().to_pylist() for b in archetype.as_component_batches()}


def test_static_styles_are_the_sdk_archetypes(paper_run):
    """The series' and bar charts' styles (colours, names, markers, the bars' abscissa) are logged once,
    static, and hold what the SDK's own archetypes hold; the bar charts' are built by hand
    (``cosim.record.columns.bar_chart_style``) and equal ``rr.BarChart``'s components other than values."""
    from cosim.record.blueprint import COLORS
    cfg, rec, result, rb = paper_run
    path = rb["path"]
    for s in ("y", "r", "u", "e"):
        assert static_components(path, f"signals/{s}") == sdk_components(rr.SeriesLines(colors=COLORS[s], names=s))
    assert static_components(path, "signals/u_left") == sdk_components(
        rr.SeriesPoints(colors=COLORS["u"], names="u left limit (where the DAC jumps)", markers="circle",
                        marker_sizes=3.0))
    M = cfg["basis.harmonics"]
    for name in ("theta", "theta_hat"):
        want = sdk_components(rr.BarChart(np.zeros(2 * M + 1), abscissa=np.arange(-M, M + 1.0), color=COLORS[name]))
        del want["BarChart:values"]
        assert static_components(path, f"coefficients/{name}") == want, name
        assert rb["entities"][f"coefficients/{name}"]["static_rows"] == 1


def test_hand_built_tensors_equal_the_sdk_converter():
    from cosim.record.blueprint import COLORS
    from cosim.record.columns import bar_chart_style, tensor_array
    rows = np.random.default_rng(1).normal(size=(4, 7))
    array = tensor_array(rows)
    array.validate(full=True)
    for i, row in enumerate(rows):
        sdk = next(b for b in rr.BarChart(row).as_component_batches() if str(b.component_descriptor()).endswith(":values"))
        assert sdk.as_arrow_array().equals(array.slice(i, 1)), i
    style = bar_chart_style(np.arange(7.0), COLORS["theta"])
    sdk = [b for b in rr.BarChart(np.zeros(7), abscissa=np.arange(7.0), color=COLORS["theta"]).as_component_batches()
           if not str(b.component_descriptor()).endswith(":values")]
    assert [b.component_descriptor() for b in style] == [b.component_descriptor() for b in sdk]
    assert all(a.as_arrow_array().equals(b.as_arrow_array()) for a, b in zip(style, sdk))


def test_reference_error_and_left_limits_round_trip(tmp_path):
    """signals/r is r(t) of the run's configuration bit for bit (the writer computes it from the recording's
    head), e = y − r; signals/u_left holds u's left limits where they differ from u at a logged point
    (every knot of a ZOH DAC whose value changes) and at the knot where a delayed θ̂[k] took over."""
    from cosim.assemble import reference_function
    cfg, rec, result, rb = record(tmp_path, **{"dac.kind": "zoh", "channel.rate_bps": 20000})
    path = rb["path"]
    T, L, idx = cfg["sim.period"], cfg["sim.steps_per_period"], rec.signal_idx
    t = np.concatenate([k * T + idx * (T / L) for k in range(result.periods)])
    got = {s: np.array([v[1][0] for v in column(path, f"signals/{s}", "Scalars:scalars")]) for s in "yre"}
    # (rows come sorted by time, and the end of period k shares its time with the start of k + 1: compare sorted)
    assert np.array_equal(np.sort(got["r"]), np.sort(reference_function(cfg)(t)))
    np.testing.assert_array_equal(got["e"], got["y"] - got["r"])
    times, values = [], []
    for k, tr in enumerate(result.traces):
        jumps = set(idx[tr.u_left[idx] != tr.u[idx]])
        d = result.timing[k].actuation_delay_s
        if d is not None and d > 0:
            jumps.add(min(int(round(d / (T / L))), L))
        for j in sorted(jumps):
            times.append(round((k * T + j * (T / L)) * 1e9))
            values.append(tr.u_left[j])
    left = column(path, "signals/u_left", "Scalars:scalars")
    switches = sum(1 for tm in result.timing if tm[3])
    assert switches > 0 and len(left) > result.periods        # both kinds of jump are there
    assert [r[0] for r in left] == sorted(times)
    np.testing.assert_array_equal([r[1][0] for r in left], [v for _, v in sorted(zip(times, values))])


def test_writer_keeps_pandas_and_pyarrow_compute_out(tmp_path):
    """The writer process never loads pandas or pyarrow.compute (≈ 0.2 s on a recording's critical path;
    ``cosim.record.writer``), and its file is complete."""
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 12})
    rec = Recorder(tmp_path / "lean.rrd", cfg, channel=None)
    rec.finish(run(cfg, on_period=rec.period))
    status = rec.sink.status()
    assert status["kept_out"] == {"pandas": True, "pyarrow.compute": True}
    rb = read_back(tmp_path / "lean.rrd")
    assert rb["footer"] and rb["entities"]["coefficients/theta"]["rows"] == 12


def test_pipe_frames_round_trip_and_a_torn_one_is_reported():
    """The writer's pipe carries each call as a frame whose arrays travel out of band: read back whole,
    and a frame cut inside its arrays (the run killed mid-write) is reported, what came before kept."""
    import io
    import queue
    from cosim.record.writer import _frame, _read_pipe
    calls = [("signals", (np.arange(5.0), np.ones(5), None, np.zeros(5)), {"left": None}),
             ("text", ("run/log", 0, "hello", "INFO"), {}),
             ("bars", ("coefficients/theta", np.arange(3), np.eye(3)[:, ::-1]), {})]   # not C-contiguous
    stream = b"".join(bytes(part) for call in calls for part in _frame(call)[0])
    first = _frame(calls[0])[0]
    inside_arrays = len(bytes(first[0])) + 20                 # the first frame cut inside its first array
    assert len(first) == 5 and len(bytes(first[1])) == 40
    for data, whole in ((stream, True), (stream[:-60], False), (stream[:inside_arrays], False)):
        inbox: queue.Queue = queue.Queue()
        _read_pipe(io.BytesIO(data), inbox)
        got = []
        while (msg := inbox.get()) is not None:
            got.append(msg)
        if whole:
            assert [m[0] for m in got] == ["signals", "text", "bars"]
            np.testing.assert_array_equal(got[0][1][0], np.arange(5.0))
            np.testing.assert_array_equal(got[2][1][2], np.eye(3)[:, ::-1])
        elif len(data) > inside_arrays:
            assert [m[0] for m in got[:-1]] == ["signals", "text"] and isinstance(got[-1], Exception)
        else:
            assert len(got) == 1 and isinstance(got[0], EOFError)


def test_finish_without_waiting_then_close(tmp_path):
    """``finish(wait=False)`` hands everything over and returns; ``close`` then waits for the complete file
    (``cosim run`` writes periods.csv in between)."""
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 12})
    rec = Recorder(tmp_path / "later.rrd", cfg)
    res = run(cfg, on_period=rec.period)
    rec.finish(res, wait=False)
    assert rec.sink.status() == {}                    # the writer has not reported yet
    rec.close()
    assert rec.bulk_bars
    rb = read_back(tmp_path / "later.rrd")
    assert rb["footer"] and "verdict: **ok**" in rb["texts"]["run/summary"]
    assert rb["entities"]["coefficients/theta"]["rows"] == 12
