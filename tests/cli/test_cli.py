"""The command line as a user types it: run, errors that write nothing, frame layout, stability."""
import json

import numpy as np
import pytest

from channel.codec import CodecConfig, encode
from channel.framing import FrameCodec
from channel.layout import frame_layout
from cosim.cli import main


def test_run_writes_summary_and_table(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--quiet", "--set", "plant.model=exact", "sim.periods=12", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "ok" and summary["periods_completed"] == 12
    lines = (out / "periods.csv").read_text().splitlines()
    assert len(lines) == 13 and lines[0].startswith("k,error_l2,error_db,nonzeros")
    printed = capsys.readouterr().out
    assert "RMS error" in printed and "bits/period" in printed and "bit rate" in printed
    # the printed frame accounting balances
    assert summary["channel"]["frames"]["balanced"] is True


def test_a_recording_that_cannot_be_written_is_a_warning_and_the_run_keeps_its_files(tmp_path, capsys):
    out = tmp_path / "run"
    (out / "run.rrd").mkdir(parents=True)            # the recording's path is taken by a directory
    rc = main(["run", "--quiet", "--set", "plant.model=exact", "sim.periods=12", "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "warning: recording" in err and "run.rrd" in err and "writer process failed" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "ok" and "recording" not in summary
    assert len((out / "periods.csv").read_text().splitlines()) == 13


def test_run_reports_its_recording(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--quiet", "--set", "plant.model=exact", "sim.periods=12", "--out", str(out)]) == 0
    rec = json.loads((out / "summary.json").read_text())["recording"]
    assert rec["bytes"] == (out / "run.rrd").stat().st_size and rec["signal_points_per_period"] == 401
    assert rec["writer"]["bulk_bars"] and rec["writer"]["cpu_s"] > 0


@pytest.mark.parametrize("setting, words", [
    ("control.mu=0", ["control.mu", "must be > 0"]),
    ("control.samples=102", ["control.samples", "K must be ≤ N"]),
    ("basis.harmonics=50.5", ["basis.harmonics", "integer"]),
    ("plant.fmu=\"/no/such.fmu\"", ["plant.fmu", "no such file"]),
    ("contrl.mu=1", ["unknown configuration key", "control.mu"]),
])
def test_bad_config_is_an_error_that_writes_nothing(tmp_path, capsys, setting, words):
    out = tmp_path / "never"
    assert main(["run", "--quiet", "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not out.exists()


def test_unstable_run_reports_verdict_and_keeps_periods(tmp_path):
    out = tmp_path / "l2"
    rc = main(["run", "--quiet", "--method", "l2", "--set", "plant.model=exact", "control.mu2=1e-5",
               "--out", str(out)])
    assert rc == 5                                   # the exit status says the verdict (cosim.exits.EXIT_CODES)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "unstable"
    rows = (out / "periods.csv").read_text().splitlines()[1:]
    assert len(rows) == summary["periods_completed"] > 0
    assert "nan" not in (out / "periods.csv").read_text().lower()


@pytest.mark.parametrize("signed", [False, True])
def test_frame_layout_covers_every_byte(signed):
    theta = np.zeros(101)
    theta[[3, 17, 40]] = [1.5, -2.0, 0.25]
    packet = encode(theta, "real", CodecConfig(value_coding="uniform"))
    frame = FrameCodec(signing_key=bytes(range(32)) if signed else None).control_frames(7, packet)[0]
    spans = [s for s in frame_layout(frame) if s.size]
    assert spans[0].offset == 0
    assert all(a.offset + a.size == b.offset for a, b in zip(spans, spans[1:]))
    assert spans[-1].offset + spans[-1].size == len(frame)
    fields = {s.name: s.value for s in frame_layout(frame)}
    assert fields["k"] == "7" and fields["n_support"] == "3"


def test_frame_command_prints_layout(capsys):
    theta = [0.0] * 101
    theta[5] = 1.0
    assert main(["frame", "--theta", json.dumps(theta)]) == 0
    out = capsys.readouterr().out
    assert "SPARSE_CONTROL" in out and "checksum" in out and "1 of 101 groups sent" in out


def test_stability_command(tmp_path, capsys):
    assert main(["stability", "--set", "plant.model=exact", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "stability.json").read_text())
    assert set(data["crossings"]) == {"closed", "open"}
    assert (tmp_path / "stability.png").stat().st_size > 1000
    assert "crosses 1" in capsys.readouterr().out


def test_long_setup_work_reports_progress_off_a_terminal(capsys):
    """Off a terminal (CI, a log) a phase says when it starts, then every ``every`` s, and when it ends."""
    from cosim.cli.args import Lines, work_progress
    assert isinstance(work_progress("identifying", "probe period", quiet=False), Lines)   # stderr: not a tty
    assert work_progress("identifying", "probe period", quiet=True) is None
    lines = Lines("identifying", "probe period", every=1e9)       # no periodic line in this test
    for done in (0, 1, 2, 3):
        lines(done, 3)
    lines.close()
    err = capsys.readouterr().err.splitlines()
    assert [e.split(" (")[0] for e in err] == ["identifying: 0/3 probe periods", "identifying: 3/3 probe periods, done"]
    stopped = Lines("closed loop", "period", every=1e9)
    stopped(1, 5)
    stopped.close()
    assert capsys.readouterr().err.splitlines()[-1].startswith("closed loop: 1/5 periods, stopped (")


def test_every_phase_of_a_run_says_when_it_starts_and_ends_off_a_terminal(tmp_path):
    """``cosim run`` with stderr on a pipe: the identification, the closed loop and the verdict's open loop
    each print a line as they start and one as they end, in the order they run (no silent phase)."""
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-m", "cosim", "run", "paper", "--set", "sim.periods=6", "--set",
                           "plant.model_source=identify", "--no-rerun", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    phases = [line.rsplit(" (", 1)[0] for line in proc.stderr.splitlines()]
    probes = [p for p in phases if p.startswith("identifying the plant: ")]
    assert probes[0].startswith("identifying the plant: 0/") and probes[-1].endswith("probe periods, done")
    starts_and_ends = [p for p in phases if not p.startswith("identifying")]
    assert starts_and_ends == ["closed loop: 1/6 periods", "closed loop: 6/6 periods, done",
                               "open loop (u = 0) for the verdict: 0/6 periods",
                               "open loop (u = 0) for the verdict: 6/6 periods, done"]
    assert phases.index(probes[-1]) < phases.index("closed loop: 1/6 periods")


def test_an_internal_error_is_one_line_and_the_traceback_is_on_request(monkeypatch, capsys):
    """A bug (here: the run command itself raising) reaches the user as one line with exit code 3."""
    from cosim.cli import build_parser, main

    def broken(args):
        raise KeyError("boom")
    monkeypatch.setattr("cosim.cli.build_parser", lambda: _with_func(build_parser(), broken))
    assert main(["run"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("cosim run: internal error (KeyError: 'boom')") and "Traceback" not in err
    monkeypatch.setenv("COSIM_TRACEBACK", "1")
    with pytest.raises(KeyError):
        main(["run"])


def _with_func(parser, func):
    """The parser with ``cosim run`` bound to ``func``."""
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    sub.choices["run"].set_defaults(func=func)
    return parser


@pytest.mark.parametrize("command", ["reproduce", "figures"])
@pytest.mark.parametrize("flags, words", [
    (["--workers", "0"], "--workers 0: need at least one worker"),
    (["--dask", "127.0.0.1:8786"], "expected a scheduler address such as tcp://127.0.0.1:8786, or local"),
    (["--dask", "tcp://127.0.0.1:8786", "--workers", "2"], "--workers applies to the local pool and --dask local"),
])
def test_bad_engine_flags_are_one_line_errors_that_write_nothing(tmp_path, capsys, command, flags, words):
    out = tmp_path / "out"
    target = out / "reproduction.md" if command == "reproduce" else out
    assert main([command, "--quick", "--quiet", "--out", str(target), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cosim {command}: ") and words in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_an_unreachable_dask_scheduler_is_a_clear_error(tmp_path, capsys, monkeypatch):
    from cosim.sweep import dask_engine
    monkeypatch.setattr(dask_engine, "CONNECT_TIMEOUT_S", 2)
    out = tmp_path / "reproduction.md"
    assert main(["reproduce", "--quick", "--quiet", "--out", str(out), "--dask", "tcp://127.0.0.1:9"]) == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err and not out.exists()


def test_figures_run_on_the_workers_asked_for(tmp_path, capsys):
    assert main(["figures", "--quick", "--quiet", "--workers", "1", "--out", str(tmp_path)]) == 0
    assert "on local process pool, 1 worker\n" in capsys.readouterr().out
    assert (tmp_path / "fig4.csv").is_file()


def test_the_exit_status_is_the_worst_verdict():
    from cosim.exits import EXIT_CODES, EXIT_HELP, exit_status
    assert [exit_status([v]) for v in ("ok", "poor", "unstable", "degraded", "failed", "interrupted")] == \
        [0, 4, 5, 6, 1, 130]
    assert exit_status(["ok", "poor", "ok"]) == 4 and exit_status(["poor", "unstable"]) == 5
    assert exit_status(["degraded", "failed"]) == 1 and exit_status([]) == 1
    assert len(set(EXIT_CODES.values()) | {2, 3}) == len(EXIT_CODES) + 2    # distinct, and not 2 or 3
    for v, code in EXIT_CODES.items():
        assert f"{code} {v}" in EXIT_HELP


def test_a_poor_run_exits_4_and_says_so_in_help(tmp_path, capsys):
    rc = main(["run", "--quiet", "--set", "plant.model=exact", "sim.periods=12", "control.mu=50", "--no-rerun",
               "--out", str(tmp_path / "p")])
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert summary["verdict"] == "poor" and rc == 4
    assert "what to try: θ[k] was 0 in every period" in summary["message"] and "control.mu = 5" in summary["message"]
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "exit status: 0 ok, 4 poor, 5 unstable" in capsys.readouterr().out


def test_a_nan_output_with_a_finite_state_is_named_as_such():
    import numpy as np

    from cosim.loop import diverged
    why = diverged(7, np.array([0.1, 0.2]), np.array([0.0, np.nan, 1.0]), 1e6)
    assert why.startswith("the plant's output is not finite in period k=7") and "sim.divergence_bound" not in why
    assert "state is no longer finite" in diverged(7, np.array([np.nan, 0.2]), np.zeros(3), 1e6)
