"""``cosim sweep`` on the local process pool, as a user runs it: twelve points → twelve rows, a rerun that skips
them, three deleted rows run again, failing points as rows, bad specs refused before anything is written,
recordings for chosen points, and Ctrl-C keeping every completed row."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import psutil
import pytest

from cosim.assemble import make_channel
from cosim.cli import main
from cosim.loop import run
from cosim.sweep.point import run_point
from cosim.sweep.spec import expand, read_spec

from .helpers import AXES_12, ROOT, SPEC_12, aborting_fmu, comparable, not_an_fmu, read_table, write_spec


def sweep(*args) -> int:
    return main(["sweep", *map(str, args), "--quiet"])


def test_twelve_points_twelve_rows_then_resumed_then_three_rerun(tmp_path, capsys):
    spec, out = write_spec(tmp_path / "s.toml", SPEC_12), tmp_path / "out"
    assert sweep(spec, "--out", out) == 0
    df = read_table(out)
    assert list(df["point"]) == list(range(12)) and df["config_hash"].is_unique
    for column in ["config_hash", *AXES_12, "verdict", "message", "rms", "average_sparsity", "mean_payload_bits",
                   "mean_wire_bits", "bit_rate_bps", "frames_sent", "frames_delivered", "frames_late", "frames_lost",
                   "frames_rejected", "wall_s", "version_cosim_ncs", "version_fmpy", "version_numpy"]:
        assert column in df.columns, column
    assert (df["verdict"] == "ok").all() and (df["frames_sent"] == df["frames_delivered"]).all()
    assert df["channel.value_coding"].tolist()[:2] == ["float32", "uniform"] and df["sim.seed"].dtype == "int64"
    # each row is what an ordinary run of its configuration gives, to the last bit
    p = expand(read_spec(spec))[7]
    res = run(p.config, channel=make_channel(p.config), keep="scalars")
    assert df.loc[7, "rms"] == res.rms and df.loc[7, "average_sparsity"] == res.average_sparsity
    assert df.loc[7, "mean_payload_bits"] == res.extra["channel"]["mean_payload_bits"]
    twin = pd.read_csv(out / "results.csv").sort_values("point").reset_index(drop=True)
    assert twin["config_hash"].tolist() == df["config_hash"].tolist() and twin["rms"].tolist() == df["rms"].tolist()
    capsys.readouterr()

    assert sweep(spec, "--out", out) == 0                    # rerun: nothing to do
    assert "12 points, 12 already in" in capsys.readouterr().err
    assert read_table(out).equals(df)

    df[~df["point"].isin([2, 5, 9])].to_parquet(out / "results.parquet")    # a user drops three rows
    assert sweep(spec, "--out", out) == 0
    captured = capsys.readouterr()
    assert "3 to run" in captured.err and "ran 3 of 3" in captured.out
    again = read_table(out)
    assert len(again) == 12 and len(pd.read_csv(out / "results.csv")) == 12
    pd.testing.assert_frame_equal(comparable(again), comparable(df), check_exact=True)   # the same bits again


def test_failing_points_are_rows_and_the_others_go_on(tmp_path):
    notzip, aborting = not_an_fmu(tmp_path / "notzip.fmu"), aborting_fmu(tmp_path / "abort.fmu")
    spec = write_spec(tmp_path / "s.toml", f"""
[base]
set = {{"plant.model" = "exact", "sim.periods" = 20}}
[[zip]]
"plant.model" = ["exact", "exact", "fmu", "fmu", "exact"]
"control.method" = ["l1", "l2", "l1", "l1", "l1"]
"control.mu2" = [0.0005, 1e-5, 0.0005, 0.0005, 0.0005]
"plant.fmu" = ["", "", "{notzip}", "{aborting}", ""]
"sim.seed" = [1, 1, 1, 1, 2]
""")
    out = tmp_path / "out"
    assert sweep(spec, "--out", out) == 0
    df = read_table(out).set_index("point")
    assert df["verdict"].tolist() == ["ok", "unstable", "failed", "crashed", "ok"]
    assert df.loc[1, "message"].startswith("diverged in period k=") and df.loc[1, "periods_completed"] < 20
    assert "is not an FMU: it is not a zip archive" in df.loc[2, "message"] and str(notzip) in df.loc[2, "message"]
    # the signal, when the pool let its exit status be read first (a loaded machine can reap it before)
    death = df.loc[3, "message"]
    assert death.startswith("WorkerDied: the worker process died under this item"), death
    assert "(signal SIGABRT)" in death or death == "WorkerDied: the worker process died under this item", death
    assert df.loc[[0, 4], "rms"].notna().all() and pd.isna(df.loc[3, "rms"])


def test_an_exception_inside_a_point_is_its_row():
    row = run_point({"source": "a task without values"})
    assert row["verdict"] == "crashed" and row["message"] == "KeyError: 'values'" and row["wall_s"] >= 0


@pytest.mark.parametrize("text, words", [
    ('[axes]\n"control.muu" = [1, 2]\n', ["axis 'control.muu'", "did you mean control.mu"]),
    ('[axes]\n"control.mu" = []\n', ["axis 'control.mu' has no values"]),
    ('[axes]\n"control.samples" = [30, 120]\n', ["point 1", "control.samples = 120", "K must be ≤ N"]),
    ('[[zip]]\n"control.mu" = [0.1]\n"sim.seed" = [1, 2]\n', ["[[zip]] 1", "'sim.seed' has 2 values"]),
])
def test_a_bad_spec_exits_2_before_anything_is_written(tmp_path, capsys, text, words):
    spec, out = write_spec(tmp_path / "s.toml", text), tmp_path / "out"
    assert sweep(spec, "--out", out) == 2
    err = capsys.readouterr().err
    assert err.startswith("cosim: configuration error: ") and str(spec) in err and "Traceback" not in err
    for w in words:
        assert w in err
    assert not out.exists()


def test_the_help_shows_the_spec_format(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["sweep", "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    for word in ("[base]", "[axes]", "[[zip]]", "linspace", "logspace", "range", "record", "--dask", "--workers",
                 'read_parquet("DIR/results.parquet")'):
        assert word in text, word


def test_a_recorded_point_writes_its_run_files(tmp_path):
    spec = write_spec(tmp_path / "s.toml", 'record = [{"sim.seed" = 2}]\n[base]\nset = {"plant.model" = "exact", '
                                           '"sim.periods" = 12}\n[axes]\n"sim.seed" = [1, 2]\n')
    out = tmp_path / "out"
    assert sweep(spec, "--out", out) == 0
    df = read_table(out)
    assert pd.isna(df.loc[0, "recording"])
    run_dir = out / df.loc[1, "recording"]
    assert run_dir == out / "runs" / f"00001-{df.loc[1, 'config_hash']}"
    assert (run_dir / "run.rrd").stat().st_size > 1000 and (run_dir / "periods.csv").exists()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "ok" and summary["rms_error"] == df.loc[1, "rms"]


@pytest.mark.parametrize("engine", [["--workers", "2"], ["--dask", "local", "--workers", "2"]],
                         ids=["pool", "dask-local"])
def test_ctrl_c_keeps_every_completed_row_and_leaves_no_worker(tmp_path, engine):
    """Ctrl-C during a sweep whose unfinished points cannot finish first, by construction: points 0-3 are
    150-period runs, points 4-39 are 10⁸-period runs (hours each), and the interrupt is sent once the four
    short rows are in — whatever the machine's speed or load, the sweep is then running long points and
    has 4 rows.  The spec's long points are then made short, and the sweep goes on from the kept rows."""
    short, long = [150] * 4, [100_000_000] * 36
    def spec_of(periods):
        return write_spec(tmp_path / "s.toml",
                          '[base]\nset = {"plant.model" = "exact"}\n[[zip]]\n'
                          f'"sim.seed" = {list(range(1, 41))}\n"sim.periods" = {periods}\n')
    spec = spec_of(short + long)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [sys.executable, "-m", "cosim", "sweep", str(spec), "--out", str(out), *engine]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)          # its own process group, as a terminal's job
    try:
        # a guard against a hang, not a timing assumption: the four short rows arrive in seconds
        deadline, children = time.monotonic() + 600, set()
        while time.monotonic() < deadline and proc.poll() is None:
            children |= {c.pid for c in psutil.Process(proc.pid).children(recursive=True)}
            if (out / "results.csv").exists() and len((out / "results.csv").read_text().splitlines()) > 4:
                break
            time.sleep(0.05)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)               # Ctrl-C: the whole group gets SIGINT
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err and "KeyboardInterrupt" not in err
    kept = read_table(out)
    assert sorted(kept["sim.seed"]) == [1, 2, 3, 4] and (kept["verdict"] == "ok").all()
    assert len(pd.read_csv(out / "results.csv")) == len(kept)
    def alive():
        out = []
        for p in children:
            try:
                if psutil.Process(p).status() != "zombie":
                    out.append(p)
            except psutil.NoSuchProcess:
                pass
        return out
    end = time.monotonic() + 120                         # a guard: a loaded machine may take a moment to reap them
    while alive() and time.monotonic() < end:
        time.sleep(0.1)
    assert children and not alive()
    spec = spec_of(short + [150] * 36)                    # the long points made short: new points, same kept rows
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0      # and it goes on from there
    done = read_table(out)
    assert sorted(done["sim.seed"]) == list(range(1, 41))
    again = done.set_index("config_hash").loc[kept["config_hash"], ["worker", "finished_utc"]]
    assert again.equals(kept.set_index("config_hash")[["worker", "finished_utc"]])     # kept rows not run again
