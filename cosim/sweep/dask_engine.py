"""Sweep points on a Dask distributed cluster, in batches (``cosim.sweep.engine`` describes the interface and the
batching rules)."""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Sized
from itertools import islice
from typing import Any, Callable

from .base import Engine, EngineError, WorkerDied, local_cores
from .forkserver import start_forkserver, stop_forkserver

CONNECT_TIMEOUT_S = 10
#: Dask batches: at least this many per worker over the items left (the last ones smaller, so the workers
#: finish together), each about this many seconds of work at most (progress and Ctrl-C lose no more), and at
#: most this many items when the items' number is not known
BATCHES_PER_WORKER = 4
BATCH_S = 0.5
MAX_BATCH = 1000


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
