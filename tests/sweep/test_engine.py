"""The engines with real processes: the local pool (spawn, one BLAS thread, a dead worker isolated to its
item), a Dask ``LocalCluster`` (its points in batches: the pool's rows in the same order, a point that kills
its worker crashing alone), and a real Dask cluster over TCP on 127.0.0.1 — a ``dask scheduler`` and two
``dask worker`` processes started here — giving the local pool's numbers bit for bit, with a third-party FMU
shipped to workers that cannot see it, and no process left behind."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from cosim.cli import main
from cosim.plant.build import build_plant_fmu
from cosim.sweep import dask_engine as dask_mod
from cosim.sweep.dask_engine import BATCH_S, MAX_BATCH, DaskEngine, batch_size, run_batch
from cosim.sweep.base import EngineError, WorkerDied
from cosim.sweep.engine import make_engine
from cosim.sweep.pool import ProcessPool
from cosim.sweep.point import crashed_row, run_point
from cosim.sweep.runner import run_sweep, tasks
from cosim.sweep.spec import expand, read_spec

from . import helpers
from .helpers import ROOT, SPEC_12, aborting_fmu, comparable, not_an_fmu, read_table, write_spec

DASK = Path(sys.executable).parent / "dask"


def test_the_pool_maps_with_indices_and_runs_in_order():
    with ProcessPool(2) as pool:
        got = dict(pool.map(helpers.square, range(9)))
        assert got == {i: i * i for i in range(9)}
        assert pool.run(helpers.square, [3, 1, 2]) == [9, 1, 4]
        assert pool.run(helpers.fail_on_three, range(5), on_error=lambda item, e: f"{item}: {e}") == \
            [0, 1, 2, "3: three is not allowed", 4]
        with pytest.raises(ValueError, match="three is not allowed"):
            pool.run(helpers.fail_on_three, range(5))


def test_a_worker_that_dies_fails_only_its_own_item():
    with ProcessPool(2) as pool:
        got = pool.run(helpers.abort_on_three, range(8), on_error=lambda item, e: e)
        assert got[:3] == [0, 1, 2] and got[4:] == [4, 5, 6, 7]
        assert isinstance(got[3], WorkerDied)
        # how it died is best effort (the pool may reap its processes before we read their exit status)
        assert "signal SIGABRT" in str(got[3]) or str(got[3]) == "the worker process died under this item"
        assert pool.run(helpers.square, [5]) == [25]          # the pool goes on


def test_what_a_crashed_worker_left_in_its_temporary_directory_is_removed():
    """A worker killed by a native crash cannot remove its FMU's extraction: the pool's workers make theirs in
    the pool's own temporary directory, and closing the pool removes it."""
    pool = ProcessPool(1)
    with pool:
        got = pool.run(helpers.extract_then_abort, [0], on_error=lambda item, e: e)
        root = pool._temp
        assert isinstance(got[0], WorkerDied) and root is not None and Path(root).is_dir()
        assert any(p.name.startswith("cosim-fmu-") for p in Path(root).iterdir())      # left by the dead worker
    assert not Path(root).exists()


def test_pool_workers_are_spawned_with_one_blas_thread(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")           # the parent's setting does not reach the workers
    with ProcessPool(2) as pool:
        states = pool.run(helpers.worker_state, range(4))
    for s in states:
        assert s["numpy_before"] is False and s["env"] == "1" and s["blas_threads"] == 1
    # a fresh interpreter (spawn), not a fork of this one
    cmdlines = {" ".join(psutil.Process(s["pid"]).cmdline()) for s in states if psutil.pid_exists(s["pid"])}
    assert all("multiprocessing.spawn" in c for c in cmdlines)


def test_engine_choices_are_checked_before_anything_is_written(tmp_path, capsys):
    spec = write_spec(tmp_path / "s.toml", '[base]\nset = {"plant.model" = "exact"}\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--dask", "tcp://h:1", "--workers", "2"]) == 2
    assert "--workers applies to the local pool" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_engine_choices_are_checked():
    with pytest.raises(EngineError, match="--workers applies to the local pool"):
        make_engine("tcp://127.0.0.1:8786", 2)
    with pytest.raises(EngineError, match="expected a scheduler address"):
        make_engine("127.0.0.1:8786")
    with pytest.raises(EngineError, match="at least one worker"):
        make_engine(None, 0)


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(dask_mod, "CONNECT_TIMEOUT_S", 2)
    spec = write_spec(tmp_path / "s.toml", '[base]\nset = {"plant.model" = "exact"}\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--dask", "tcp://127.0.0.1:9", "--quiet"]) == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err


def test_dask_local_gives_the_pools_numbers(tmp_path):
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    spec = write_spec(tmp_path / "s.toml", SPEC_12)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "pool"), "--quiet"]) == 0
    assert main(["sweep", str(spec), "--out", str(tmp_path / "dask"), "--dask", "local", "--workers", "2",
                 "--quiet"]) == 0
    pool, dask = read_table(tmp_path / "pool"), read_table(tmp_path / "dask")
    assert len(dask) == 12 and (dask["verdict"] == "ok").all()
    pd.testing.assert_frame_equal(comparable(dask), comparable(pool), check_exact=True)
    assert dask["worker"].nunique() == 2 and set(dask["worker"]).isdisjoint(pool["worker"])
    left = {p.pid for p in psutil.Process().children(recursive=True) if not _resource_tracker(p)} - before
    assert _alive(left) == []                      # the pool's and the LocalCluster's processes are gone


@pytest.mark.parametrize("dask", [[], ["--dask", "local"]])
def test_an_engine_started_ahead_is_stopped_when_the_table_refuses_the_sweep(tmp_path, capsys, dask):
    """A new table's sweep starts its engine's processes (the pool's workers, a LocalCluster's forkserver) before
    its table is opened: a directory in use by another sweep still exits 2 with its message, and none is left."""
    import fcntl

    from cosim.sweep.table import LOCK
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    spec = write_spec(tmp_path / "s.toml", SPEC_12)
    (tmp_path / "out").mkdir()
    with open(tmp_path / "out" / LOCK, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)              # as another sweep holds it
        assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "2", "--quiet", *dask]) == 2
    assert "is in use by another sweep" in capsys.readouterr().err
    left = {p.pid for p in psutil.Process().children(recursive=True) if not _resource_tracker(p)} - before
    assert _alive(left) == []


def test_dask_batches_are_sized_by_the_items_left_the_workers_and_an_items_time():
    assert batch_size(60, 2, None) == 1                     # nothing measured yet: one item a task
    assert batch_size(56, 2, 0.03) == 7                      # four batches per worker over what is left
    assert batch_size(8, 2, 0.03) == 1                       # towards the end, smaller: the workers end together
    assert batch_size(10_000, 2, 0.03) == int(BATCH_S / 0.03)     # no more than BATCH_S of work
    assert batch_size(10_000, 2, 30.0) == 1                  # long items: one a task, as unbatched
    assert batch_size(None, 2, 1e-6) == batch_size(10**9, 2, 0.0) == MAX_BATCH
    assert run_batch(helpers.fail_on_three, [2, 3, 4])[0][:2] == (True, 2)
    ok, error, seconds = run_batch(helpers.fail_on_three, [2, 3, 4])[1]
    assert not ok and isinstance(error, ValueError) and seconds >= 0


def _batch_sizes(eng, monkeypatch) -> list[int]:
    """The items of each task ``eng`` submits from now on (0: one item as its own task, unbatched)."""
    sizes: list[int] = []
    submit = eng.client.submit

    def spy(fn, *args, **kwargs):
        sizes.append(len(args[1]) if fn is run_batch else 0)
        return submit(fn, *args, **kwargs)
    monkeypatch.setattr(eng.client, "submit", spy)
    return sizes


def test_batched_dask_gives_the_pools_rows_in_the_same_order(tmp_path, monkeypatch):
    points = expand(read_spec(write_spec(tmp_path / "s.toml", SPEC_12)))
    with ProcessPool(2) as pool:
        assert run_sweep(points, tmp_path / "pool", pool).ran == 12
        rows = pool.run(run_point, list(tasks(points, pool)), on_error=crashed_row)
    with DaskEngine(None, 2, batch=5) as eng:
        sizes = _batch_sizes(eng, monkeypatch)
        assert run_sweep(points, tmp_path / "dask", eng).ran == 12
        assert sizes == [5, 5, 2]                            # three tasks for the twelve points
        batched = eng.run(run_point, list(tasks(points, eng)), on_error=crashed_row)
        eng.batch = None                                     # sized as the map goes: the same values, in order
        del sizes[:]
        assert eng.run(helpers.square, range(60)) == [i * i for i in range(60)] and max(sizes) > 1
    pd.testing.assert_frame_equal(comparable(read_table(tmp_path / "dask")), comparable(read_table(tmp_path / "pool")),
                                  check_exact=True)

    def same(r):
        return {k: v for k, v in r.items() if k not in helpers.VOLATILE}
    assert [same(r) for r in batched] == [same(r) for r in rows]


def test_a_failing_point_inside_a_dask_batch_leaves_its_batch_mates_rows(tmp_path, monkeypatch):
    """A point that raises is its own error; one whose FMU kills the worker fails its batch, whose points then
    run one a task, alone (as unbatched): only it is crashed, and its batch-mates' rows are the pool's."""
    notzip, aborting = not_an_fmu(tmp_path / "notzip.fmu"), aborting_fmu(tmp_path / "abort.fmu")
    spec = write_spec(tmp_path / "s.toml", f"""
[base]
set = {{"plant.model" = "exact", "sim.periods" = 20}}
[[zip]]
"plant.model" = ["exact", "exact", "fmu", "fmu", "exact", "exact"]
"control.method" = ["l1", "l2", "l1", "l1", "l1", "l1"]
"control.mu2" = [0.0005, 1e-5, 0.0005, 0.0005, 0.0005, 0.0005]
"plant.fmu" = ["", "", "{notzip}", "{aborting}", "", ""]
"sim.seed" = [1, 1, 1, 1, 2, 3]
""")
    points = expand(read_spec(spec))
    with DaskEngine(None, 2, batch=4) as eng:
        sizes = _batch_sizes(eng, monkeypatch)
        got = eng.run(helpers.fail_on_three, range(8), on_error=lambda item, e: type(e).__name__)
        assert got == [0, 1, 2, "ValueError", 4, 5, 6, 7] and sizes == [4, 4]     # a raise fails no batch
        del sizes[:]
        assert run_sweep(points, tmp_path / "dask", eng).ran == 6
        assert sizes[:2] == [4, 2] and set(sizes[2:]) == {0} and len(sizes) >= 6    # the dead batch's points
    with ProcessPool(2) as pool:
        run_sweep(points, tmp_path / "pool", pool)
    dask, pool = read_table(tmp_path / "dask"), read_table(tmp_path / "pool")
    assert dask["verdict"].tolist() == pool["verdict"].tolist() == ["ok", "unstable", "failed", "crashed", "ok", "ok"]
    assert dask.loc[3, "message"].startswith("KilledWorker: ") and pd.isna(dask.loc[3, "rms"])
    mates = [0, 1, 2, 4, 5]
    pd.testing.assert_frame_equal(comparable(dask).loc[mates], comparable(pool).loc[mates], check_exact=True)


# -- a real cluster --------------------------------------------------------------------------------------
def _tree(pids: list[int]) -> set[int]:
    found = set()
    for pid in pids:
        try:
            found |= {pid, *(c.pid for c in psutil.Process(pid).children(recursive=True))}
        except psutil.NoSuchProcess:
            pass
    return found


def _resource_tracker(p) -> bool:
    """multiprocessing's resource tracker: one per interpreter, started by its first spawned process and kept
    until the interpreter exits, by design (not a process a sweep left behind)."""
    try:
        return "resource_tracker" in " ".join(p.cmdline())
    except psutil.Error:
        return False


def _alive(pids: set[int], grace_s: float = 10.0) -> list[int]:
    """The processes of ``pids`` still running (not zombies) after ``grace_s``: one told to stop may take a
    moment to exit on a loaded machine; one that never does is still caught."""
    import time
    deadline = time.monotonic() + grace_s
    while True:
        out = []
        for pid in pids:
            try:
                if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                    out.append(pid)
            except psutil.NoSuchProcess:
                pass
        if not out or time.monotonic() > deadline:
            return out
        time.sleep(0.1)


@pytest.fixture
def cluster(tmp_path):
    """``dask scheduler`` on 127.0.0.1 (an ephemeral port, read from its scheduler file) and two
    ``dask worker ADDRESS --nthreads 1``, started in a directory of their own (they do not see the test's
    relative paths); stopped afterwards, and every process they started is checked gone."""
    home = tmp_path / "cluster"
    home.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    file = home / "scheduler.json"
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(file)], cwd=home, env=env,
                              stdout=subprocess.DEVNULL, stderr=open(home / "scheduler.log", "w"))]
    try:
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (home / "scheduler.log").read_text()
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(subprocess.Popen([str(DASK), "worker", address, "--nthreads", "1", "--no-dashboard",
                                           "--host", "127.0.0.1", "--local-directory", str(home / f"w{i}")],
                                          cwd=home, env=env, stdout=subprocess.DEVNULL,
                                          stderr=open(home / f"worker{i}.log", "w")))
        from distributed import Client
        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
        started = _tree([p.pid for p in procs])
        assert len(started) >= 5                   # the scheduler, two nannies and their two worker processes
        yield address
        started |= _tree([p.pid for p in procs])
    finally:
        for group in (procs[1:], procs[:1]):      # the workers, then the scheduler (a worker whose scheduler
            for p in group:                       # went first waits for it before it ends)
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in group:
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    deadline = time.monotonic() + 10              # helpers (a resource tracker) end when their pipe closes
    while _alive(started) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = {pid: " ".join(psutil.Process(pid).cmdline()) for pid in _alive(started)}
    assert left == {}, "cluster processes left behind"


def test_a_real_cluster_gives_the_local_numbers_and_gets_the_fmu_shipped(tmp_path, cluster, monkeypatch):
    monkeypatch.chdir(tmp_path)                    # the spec names the FMUs relative to here: no worker sees them
    (tmp_path / "fmu").mkdir()
    shutil.copy(build_plant_fmu(), tmp_path / "fmu" / "plant.fmu")       # a "third-party" FMU: identified
    not_an_fmu(tmp_path / "fmu" / "notzip.fmu")
    write_spec(tmp_path / "s.toml", SPEC_12)
    write_spec(tmp_path / "fmu.toml", '[base]\nset = {"sim.periods" = 20}\n'
                                      '[axes]\n"plant.fmu" = ["fmu/plant.fmu", "fmu/notzip.fmu"]\n')
    with DaskEngine(cluster) as eng:              # the workers imported this cosim and run one BLAS thread
        assert eng.workers == 2 and {p["blas_threads"] for p in eng.probes.values()} == {1}
        assert eng.run(helpers.square, range(5)) == [0, 1, 4, 9, 16]
        assert eng.run(helpers.fail_on_three, range(5), on_error=lambda item, e: type(e).__name__)[3] == "ValueError"
    from cosim.record import metadata
    real = metadata.versions()
    with monkeypatch.context() as m, \
            pytest.warns(UserWarning, match=r"other versions than this process: numpy .* \(here 0.0\)"):
        m.setattr(metadata, "versions", lambda: {**real, "numpy": "0.0"})     # as if this process had another
        DaskEngine(cluster).close()
    for spec in ("s.toml", "fmu.toml"):
        assert main(["sweep", spec, "--out", f"dask-{spec}", "--dask", cluster, "--quiet"]) == 0
        assert main(["sweep", spec, "--out", f"pool-{spec}", "--quiet"]) == 0
        dask, pool = read_table(tmp_path / f"dask-{spec}"), read_table(tmp_path / f"pool-{spec}")
        pd.testing.assert_frame_equal(comparable(dask), comparable(pool), check_exact=True)
    dask = read_table(tmp_path / "dask-s.toml")
    assert len(dask) == 12 and (dask["verdict"] == "ok").all() and dask["worker"].nunique() == 2
    fmu = read_table(tmp_path / "dask-fmu.toml").set_index("plant.fmu")
    assert fmu.loc["fmu/plant.fmu", "verdict"] == "ok" and fmu.loc["fmu/notzip.fmu", "verdict"] == "failed"
    assert fmu.loc["fmu/notzip.fmu", "message"].startswith("fmu/notzip.fmu is not an FMU")   # the user's path
    assert list(Path(tempfile.gettempdir()).glob("cosim-sweep-files/*/plant.fmu"))      # its copy, by hash
    assert main(["sweep", "s.toml", "--out", "dask-s.toml", "--dask", cluster, "--quiet"]) == 0  # nothing new
    assert len(read_table(tmp_path / "dask-s.toml")) == 12
