"""Where a sweep's points run: a local process pool (default) or a Dask distributed cluster.

Both have one interface, for sweeps and for studies that submit many configurations::

    with make_engine(dask=None, workers=None) as engine:        # all local cores
        for i, value in engine.map(fn, items, on_error=None):   # as they complete, with the item's index
            ...
        values = engine.run(fn, items)                          # the same, returned in the items' order

``fn`` must be picklable by reference (a module-level function) and is called as ``fn(item)`` in a worker
process.  When ``fn`` raises, or the worker process dies under it, ``map`` raises that error — or, given
``on_error(item, error)``, yields what that returns in the item's place and goes on.  At most ``window``
tasks are in flight, so a long iterable is consumed lazily.  Leaving the ``with`` block on an exception
(Ctrl-C) cancels what is queued and stops the workers at once.

* ``ProcessPool``: ``concurrent.futures.ProcessPoolExecutor`` in the *spawn* context (a fresh interpreter:
  ``cosim.sweep.worker.init_pool_worker`` sets one BLAS thread before numpy is imported, and leaves Ctrl-C to
  this process).  A worker that dies (a segfault in an FMU's binary) breaks the whole pool: the pool is
  restarted and the items that were in flight run again one at a time, so only the item that kills its
  worker alone gets the error (``WorkerDied``).  Workers share this machine's files (``shares_files``).
* ``DaskEngine``: tasks on an existing cluster (``tcp://HOST:PORT``) or on a ``LocalCluster`` it starts
  (processes, one thread each, forked from a forkserver that has imported distributed and cosim's point
  modules once: ``start_forkserver``; ``Ahead`` starts it before the sweep is prepared).  A task runs a batch of items in turn (``run_batch``): a Dask task costs
  milliseconds to dispatch, a sweep point tens of them.  The first items go one a task, then a batch is
  ``batch_size``: about four per worker over the items left (smaller towards the end, so the workers
  finish together) and at most ``BATCH_S`` of work by the items' measured time.  A batch's items are
  yielded together when it ends: progress advances a batch at a time, and Ctrl-C loses the finished items
  of the batches it cancels.  An item that raises is its own error; the others of its batch go on.  A task
  whose worker dies is retried by the scheduler and then fails with ``KilledWorker``: a batch that fails so
  (or is lost, or whose result cannot travel back) has its items run again one a task, as if unbatched,
  and alone on the cluster once the tasks in flight are done (a worker's death also counts against the
  tasks queued beside it), so only the item that kills its worker gets that error.  Workers may not share
  this machine's disk: ``share(data)`` leaves the bytes with the scheduler and returns a handle to put in
  the items (``handle.data()`` in the task fetches them).
"""
from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Sized
from itertools import islice
from typing import Any, Callable, Iterable, Iterator

#: tasks in flight per worker (keeps every worker busy while results travel back)
WINDOW_PER_WORKER = 2
CONNECT_TIMEOUT_S = 10
#: Dask batches: at least this many per worker over the items left (the last ones smaller, so the workers
#: finish together), each about this many seconds of work at most (progress and Ctrl-C lose no more), and at
#: most this many items when the items' number is not known
BATCHES_PER_WORKER = 4
BATCH_S = 0.5
MAX_BATCH = 1000


class EngineError(RuntimeError):
    """The engine cannot start or be reached (a setup problem, said before any point runs)."""


class WorkerDied(RuntimeError):
    """The worker process died while running the item (a crash in native code, or it was killed)."""


def local_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


class Engine:
    """``map`` / ``run`` over worker processes (see the module docstring)."""

    name = "engine"
    workers = 1
    shares_files = True

    @property
    def window(self) -> int:
        return max(1, WINDOW_PER_WORKER * self.workers)

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any],
            on_error: Callable[[Any, BaseException], Any] | None = None) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any],
            on_error: Callable[[Any, BaseException], Any] | None = None) -> list[Any]:
        """``fn`` over ``items``, the results in the items' order."""
        items = list(items)
        out: list[Any] = [None] * len(items)
        for i, value in self.map(fn, items, on_error):
            out[i] = value
        return out

    def share(self, data: bytes) -> Any:
        """A handle for ``data`` to put in items: the bytes themselves, or an object whose ``data()`` returns
        them in the worker."""
        return data

    def close(self, abort: bool = False) -> None:
        pass

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(abort=exc_type is not None)

    @staticmethod
    def _failed(on_error, item, error: BaseException):
        if on_error is None:
            raise error
        return on_error(item, error)


class ProcessPool(Engine):
    """A local process pool over ``workers`` processes (default: every core)."""

    shares_files = True

    def __init__(self, workers: int | None = None):
        check_choice(None, workers)
        self.workers = workers or local_cores()
        self.name = f"local process pool, {self.workers} worker{'s' if self.workers > 1 else ''}"
        self._pool = None
        self._seen: dict = {}           # the pool's worker processes, kept: a broken pool may drop them first
        self._temp: str | None = None   # the workers' temporary directory, removed at close (init_pool_worker)

    def _submit(self, fn, item):
        """``fn(item)`` on the pool (started on first use).  The pool starts its processes inside ``submit``:
        with SIGINT ignored there, they ignore it from their first instruction (``init_pool_worker`` again)."""
        from .worker import init_pool_worker, sigint_ignored
        if self._pool is None:
            import multiprocessing
            import tempfile
            from concurrent.futures import ProcessPoolExecutor
            if self._temp is None:
                self._temp = tempfile.mkdtemp(prefix="cosim-pool-")
            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=init_pool_worker, initargs=(self._temp,))
        with sigint_ignored():
            future = self._pool.submit(fn, item)
        self._seen.update(getattr(self._pool, "_processes", None) or {})
        return future

    def start(self, tasks: int | None = None) -> "ProcessPool":
        """Start the worker processes now (as many as ``tasks`` will use, at most ``workers``), each importing what
        a point needs (``warm``), so that they start while the sweep is still being prepared."""
        from .worker import warm
        for _ in range(min(self.workers, tasks or self.workers)):  # the pool adds a process a task, up to its size
            self._submit(warm, None)
        return self

    def _death(self) -> str:
        """How the pool's dead worker ended (its exit code or signal), best effort."""
        import signal
        procs = list({**self._seen, **(getattr(self._pool, "_processes", None) or {})}.values())
        for p in procs:              # its pipe can close a moment before its exit status is there
            p.join(2.0)
        codes = [p.exitcode for p in procs]
        # the pool terminates (SIGTERM) the others once one has died: the odd one out is the dead one
        dead = sorted((c for c in codes if c not in (None, 0)), key=lambda c: c == -signal.SIGTERM)
        if not dead:
            return "the worker process died under this item"
        code = dead[0]
        how = f"signal {signal.Signals(-code).name}" if code < 0 and -code in signal.valid_signals() \
            else f"exit code {code}"
        return f"the worker process died under this item ({how}): a crash in native code (an FMU's binary?) " \
               "or the process was killed"

    def map(self, fn, items, on_error=None):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool
        source = iter(enumerate(items))
        retry: deque = deque()               # in flight when a worker died: again, one at a time
        inflight: dict[Any, tuple[int, Any, bool]] = {}
        exhausted = False
        try:
            while True:
                if retry:
                    if not inflight:
                        i, item = retry.popleft()
                        inflight[self._submit(fn, item)] = (i, item, True)
                else:
                    while not exhausted and len(inflight) < self.window:
                        nxt = next(source, None)
                        if nxt is None:
                            exhausted = True
                            break
                        inflight[self._submit(fn, nxt[1])] = (nxt[0], nxt[1], False)
                if not inflight:
                    return
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                    wait(list(inflight))     # a broken pool fails every future at once
                    done = set(inflight)
                broken = False
                for f in done:
                    i, item, solo = inflight.pop(f)
                    error = f.exception()
                    if error is None:
                        yield i, f.result()
                    elif isinstance(error, BrokenProcessPool):
                        broken = True
                        if solo:
                            yield i, self._failed(on_error, item, WorkerDied(self._death()))
                        else:
                            retry.append((i, item))
                    else:
                        yield i, self._failed(on_error, item, error)
                if broken:
                    self._pool.shutdown(wait=True)
                    self._pool = None
                    self._seen = {}
        finally:
            for f in inflight:
                f.cancel()

    def close(self, abort: bool = False) -> None:
        pool, self._pool = self._pool, None
        self._seen = {}
        try:
            self._close(pool, abort)
        finally:                             # what the workers left in their temporary directory, crashed ones too
            if self._temp is not None:
                import shutil
                shutil.rmtree(self._temp, ignore_errors=True)
                self._temp = None

    @staticmethod
    def _close(pool, abort: bool) -> None:
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        if abort:                            # Ctrl-C: do not wait for the points in flight
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
            for p in procs:
                p.join(5)
                if p.is_alive():
                    p.kill()
                    p.join()
        pool.shutdown(wait=True, cancel_futures=True)


class DaskEngine(Engine):
    """Tasks on a Dask distributed cluster: ``address`` ``tcp://HOST:PORT``, or None for a ``LocalCluster``
    of ``workers`` processes with one thread each (default: every core).  A task runs a batch of items
    (``run_batch``): ``batch`` items, or, by default, as many as ``batch_size`` says."""

    shares_files = False

    def __init__(self, address: str | None = None, workers: int | None = None, batch: int | None = None):
        import logging

        self.batch = batch                   # items a task; None: chosen as the map goes (``batch_size``)
        self.cluster = None
        self._shared: list[str] = []
        self._config = None                  # the forkserver's dask setting while a LocalCluster runs
        if address is None and start_forkserver():
            import dask
            import distributed.utils
            self._config = dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
            # distributed's own forkserver set-up would import its optional packages (pandas…) here and name
            # them as the preload: the server runs already, with its own (a private flag, harmless if gone)
            distributed.utils._forkserver_preload_set = True
        from distributed import Client, LocalCluster
        try:
            if address is None:
                from .worker import sigint_ignored
                n = workers or local_cores()
                with sigint_ignored():       # its worker processes leave Ctrl-C to this one, which closes them
                    self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                                dashboard_address=None, silence_logs=logging.CRITICAL)
                self.client = Client(self.cluster)
            else:
                self.client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as e:
            self.close()
            raise EngineError(f"cannot reach the Dask scheduler at {address} ({e}); start one with `dask scheduler` "
                              "and `dask worker ADDRESS --nthreads 1`, or use --dask local") from None
        try:
            self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except TimeoutError:
            self.close()
            raise EngineError(f"the Dask cluster at {address} has no workers (waited {CONNECT_TIMEOUT_S} s)") from None
        self.workers = sum(self.client.nthreads().values())
        where = "LocalCluster" if address is None else f"Dask cluster {address}"
        self.name = f"{where}, {self.workers} worker thread{'s' if self.workers > 1 else ''}"
        self.probes = self._probe(address)

    def _probe(self, address) -> dict:
        """Every worker imports cosim and sets one BLAS thread before the first task (a clear error if not)."""
        import warnings

        from ..record.metadata import versions
        from .worker import probe
        try:
            probes = self.client.run(probe)
        except (ImportError, AttributeError) as e:
            self.close()
            raise EngineError(f"the Dask workers at {address} cannot import this cosim ({type(e).__name__}: {e}): "
                              "install cosim-ncs in the workers' environment, or start them with PYTHONPATH set to "
                              "the directory that holds the cosim package") from None
        here = versions()
        other = sorted({f"{k} {v} (here {here.get(k)})" for p in probes.values()
                        for k, v in p["versions"].items() if v != here.get(k)})
        if other:
            warnings.warn(f"the Dask workers run other versions than this process: {', '.join(other)}; each row "
                          "records the versions of the worker that made it")
        return probes

    def share(self, data: bytes) -> "SharedBytes":
        """The bytes held by the scheduler (a ``distributed.Variable``): a worker fetches them only when its
        machine lacks the file, and they outlive any worker (scattered data dies with the workers holding it)."""
        import hashlib

        from distributed import Variable
        name = f"cosim-sweep-file-{hashlib.sha256(data).hexdigest()[:32]}"
        if name not in self._shared:
            Variable(name, client=self.client).set(data)
            self._shared.append(name)
        return SharedBytes(name)

    def _batch_size(self, remaining: int | None, item_s: float | None) -> int:
        """How many items the next task runs (``batch``, when set; else ``batch_size``)."""
        return self.batch or batch_size(remaining, self.workers, item_s)

    def map(self, fn, items, on_error=None):
        from distributed import as_completed
        count = len(items) if isinstance(items, Sized) else None
        source = iter(enumerate(items))
        retry: deque = deque()               # the items of a batch that failed whole: again, one a task, alone
        running = as_completed()
        index: dict[str, tuple[list[tuple[int, Any]], bool]] = {}    # key → its (index, item)s, batched?
        taken, item_s = 0, None              # items drawn so far; seconds an item took in the latest batch

        def submit(chunk: list[tuple[int, Any]], batched: bool) -> None:
            f = self.client.submit(run_batch, fn, [item for _, item in chunk], pure=False) if batched \
                else self.client.submit(fn, chunk[0][1], pure=False)     # as unbatched: its failure the item's
            index[f.key] = (chunk, batched)
            running.add(f)

        def fill() -> None:
            nonlocal taken
            if retry:                        # alone on the cluster, once the others are done: a worker that dies
                if not index:                # then takes no other task's item with it
                    submit([retry.popleft()], False)
                return
            while len(index) < self.window:
                chunk = list(islice(source, self._batch_size(None if count is None else count - taken, item_s)))
                if not chunk:
                    return
                taken += len(chunk)
                submit(chunk, True)

        try:
            fill()
            for f in running:
                chunk, batched = index.pop(f.key)
                if batched:
                    try:
                        results = f.result() if f.status == "finished" else None
                    except Exception:        # noqa: BLE001 - its result did not come back: the items run alone
                        results = None
                    f.release()
                    if results is None:      # a worker died under it (KilledWorker), it was lost, or its result
                        retry.extend(chunk)  # could not travel: its items again, one a task, as unbatched
                        fill()
                        continue
                    item_s = sum(s for _, _, s in results) / len(results)
                    fill()
                    for (i, item), (ok, value, _) in zip(chunk, results):
                        yield i, (value if ok else self._failed(on_error, item, value))
                    continue
                (i, item), = chunk
                if f.status == "finished":
                    value = f.result()
                elif f.status == "error":       # fn raised, or KilledWorker: its worker died too often
                    value = self._failed(on_error, item, f.exception())
                else:
                    value = self._failed(on_error, item, WorkerDied(f"the task ended {f.status}"))
                f.release()
                fill()
                yield i, value
        finally:
            left = list(getattr(running, "futures", ()))
            if left:
                self.client.cancel(left)

    def close(self, abort: bool = False) -> None:
        client, cluster = getattr(self, "client", None), self.cluster
        self.client, self.cluster = None, None
        config, self._config = self._config, None
        try:
            if client is not None:
                from distributed import Variable
                for name in getattr(self, "_shared", ()):
                    Variable(name, client=client).delete()
                client.close()
            if cluster is not None:
                cluster.close()
        finally:
            if config is not None:            # its workers are gone: the forkserver too, and dask's setting
                stop_forkserver()
                config.__exit__(None, None, None)


def batch_size(remaining: int | None, workers: int, item_s: float | None) -> int:
    """How many items a Dask task runs: one until an item's time is measured (``item_s``, seconds in its
    worker), then enough that the ``remaining`` items (None: not known) make ``BATCHES_PER_WORKER`` batches
    per worker, and no more than ``BATCH_S`` seconds of work."""
    if item_s is None:
        return 1
    by_time = int(BATCH_S / item_s) if item_s > 0 else MAX_BATCH
    by_share = MAX_BATCH if remaining is None else -(-remaining // (BATCHES_PER_WORKER * workers))
    return max(1, min(by_time, by_share, MAX_BATCH))


def run_batch(fn: Callable[[Any], Any], items: list[Any]) -> list[tuple[bool, Any, float]]:
    """A Dask task of ``DaskEngine.map``: ``fn`` over ``items`` in turn, for each (True, its value, seconds)
    or, when ``fn`` raised, (False, the exception, seconds) — one item's error is its own, and the others go
    on."""
    out = []
    for item in items:
        t0 = time.perf_counter()
        try:
            out.append((True, fn(item), time.perf_counter() - t0))
        except Exception as error:  # noqa: BLE001 - the item's error, given back to map's on_error
            out.append((False, error, time.perf_counter() - t0))
    return out


class SharedBytes:
    """A handle to bytes a ``DaskEngine`` shared; ``data()`` in a task fetches them from the scheduler."""

    def __init__(self, name: str):
        self.name = name

    def data(self) -> bytes:
        from distributed import Variable, get_client
        return Variable(self.name, client=get_client()).get()


def check_choice(dask: str | None = None, workers: int | None = None) -> None:
    """The engine's arguments, checked before anything starts (``EngineError``)."""
    if workers is not None and workers < 1:
        raise EngineError(f"--workers {workers}: need at least one worker")
    if dask not in (None, "local"):
        if workers is not None:
            raise EngineError("--workers applies to the local pool and --dask local; an existing Dask cluster has "
                              "the workers it has")
        if "://" not in dask:
            raise EngineError(f"--dask {dask!r}: expected a scheduler address such as tcp://127.0.0.1:8786, or local")


def make_engine(dask: str | None = None, workers: int | None = None) -> Engine:
    """``dask`` None: a local process pool; "local": a ``LocalCluster``; else a scheduler address."""
    check_choice(dask, workers)
    if dask is None:
        return ProcessPool(workers)
    return DaskEngine(None if dask == "local" else dask, workers)


#: what a worker process spawned by a Nanny gets from it before it starts (``distributed.nanny.pre-spawn-environ``'s
#: defaults and the hash seed it fixes); one forked from the forkserver has them from the forkserver's start
PRE_SPAWN_ENV = {"MALLOC_TRIM_THRESHOLD_": "65536", "PYTHONHASHSEED": "6640"}


def start_forkserver() -> bool:
    """Start multiprocessing's forkserver (one per interpreter) for a LocalCluster's worker processes, when this
    platform has one; False if not (they are then spawned).  The server is a fresh interpreter that imports
    distributed and ``POINT_MODULES`` once, with one BLAS thread, alongside this process; each worker is then a
    fork of it, so it neither imports them again (≈ 0.5 s a worker, two at once on two cores) nor finalises an
    interpreter at its end (a fork ends with ``os._exit``).  Call it on the main thread: the server starts with
    Ctrl-C ignored, as its forks do (the Nanny's spawned workers inherit the same).  Stopped by ``DaskEngine.close``
    once its workers are gone, else at exit (``stop_forkserver``)."""
    import multiprocessing
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    import atexit
    from multiprocessing import forkserver

    from .worker import POINT_MODULES, THREAD_VARIABLES, sigint_ignored
    if getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None) is not None:
        return True                          # started already (if it died since, a worker's start restarts it)
    multiprocessing.get_context("forkserver").set_forkserver_preload(["distributed", *POINT_MODULES])
    from ..children import python_path                   # the server imports this cosim whatever its sys.path
    env = {**THREAD_VARIABLES, **{k: os.environ.get(k, v) for k, v in PRE_SPAWN_ENV.items()},
           "PYTHONPATH": python_path()}
    saved = {k: os.environ.get(k) for k in env}
    with sigint_ignored():
        os.environ.update(env)
        try:
            forkserver.ensure_running()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    if not _forkserver_atexit:           # after the command's end_resource_tracker: runs before it
        atexit.register(stop_forkserver)
        _forkserver_atexit.append(True)
    return True


_forkserver_atexit: list[bool] = []


def stop_forkserver() -> None:
    """Stop the forkserver, if one runs (its workers gone): it would otherwise end only after this process, and
    stay in the command's process group a moment (holding the resource tracker's pipe).  At once, even while it
    is still importing its modules."""
    import signal
    import sys
    forkserver = sys.modules.get("multiprocessing.forkserver")
    server = getattr(forkserver, "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        server._stop()                   # closes its pipe and reaps it (private: CPython 3.8-3.13)
    except (AttributeError, OSError):
        pass


class Ahead:
    """What of an engine can start before the sweep needs it, started now, while the sweep is still being
    prepared: the local pool's worker processes (``dask`` None; ``tasks`` of them at most, each importing what a
    point needs: ``ProcessPool.start``) or a LocalCluster's forkserver (``dask`` "local": ``start_forkserver``;
    the cluster itself starts when it is asked for, on this thread — in a thread it would only compete with this
    one's imports for the interpreter).  Calling it returns the engine, which the caller then owns and closes
    (``run_sweep`` takes it as its engine function); ``close()`` stops what it started if it never was."""

    def __init__(self, dask: str | None = None, workers: int | None = None, tasks: int | None = None):
        check_choice(dask, workers)
        if dask not in (None, "local"):
            raise ValueError("only the local pool and a LocalCluster start ahead")
        self._dask, self._workers, self._taken = dask, workers, False
        self._pool: ProcessPool | None = None
        if dask is None:
            self._pool = ProcessPool(workers).start(tasks)
        else:
            start_forkserver()

    def __call__(self) -> Engine:
        self._taken = True
        if self._dask is not None:
            return DaskEngine(None, self._workers)
        pool, self._pool = self._pool, None
        return pool if pool is not None else ProcessPool(self._workers)

    def close(self) -> None:
        """Stop what was started if the engine was never taken (at once: nothing ran on it)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.close(abort=True)
        if self._dask is not None and not self._taken:
            stop_forkserver()
