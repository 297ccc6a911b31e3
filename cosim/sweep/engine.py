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

* ``ProcessPool`` (``cosim.sweep.pool``): ``concurrent.futures.ProcessPoolExecutor`` in the *spawn* context (a fresh interpreter:
  ``cosim.sweep.worker.init_pool_worker`` sets one BLAS thread before numpy is imported, and leaves Ctrl-C to
  this process).  A worker that dies (a segfault in an FMU's binary) breaks the whole pool: the pool is
  restarted and the items that were in flight run again one at a time, so only the item that kills its
  worker alone gets the error (``WorkerDied``).  Workers share this machine's files (``shares_files``).
* ``DaskEngine`` (``cosim.sweep.dask_engine``): tasks on an existing cluster (``tcp://HOST:PORT``) or on a ``LocalCluster`` it starts
  (processes, one thread each, forked from a forkserver that has imported distributed and cosim's point
  modules once: ``cosim.sweep.forkserver``; ``Ahead`` starts it before the sweep is prepared).  A task runs a
  batch of items in turn (``run_batch``): a Dask task costs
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

from .base import Engine, check_choice


def make_engine(dask: str | None = None, workers: int | None = None) -> Engine:
    """``dask`` None: a local process pool; "local": a ``LocalCluster``; else a scheduler address."""
    check_choice(dask, workers)
    if dask is None:
        from .pool import ProcessPool
        return ProcessPool(workers)
    from .dask_engine import DaskEngine
    return DaskEngine(None if dask == "local" else dask, workers)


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
        from .forkserver import start_forkserver
        from .pool import ProcessPool
        self._dask, self._workers, self._taken = dask, workers, False
        self._pool: ProcessPool | None = None
        if dask is None:
            self._pool = ProcessPool(workers).start(tasks)
        else:
            start_forkserver()

    def __call__(self) -> Engine:
        self._taken = True
        if self._dask is not None:
            from .dask_engine import DaskEngine
            return DaskEngine(None, self._workers)
        from .pool import ProcessPool
        pool, self._pool = self._pool, None
        return pool if pool is not None else ProcessPool(self._workers)

    def close(self) -> None:
        """Stop what was started if the engine was never taken (at once: nothing ran on it)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.close(abort=True)
        if self._dask is not None and not self._taken:
            from .forkserver import stop_forkserver
            stop_forkserver()
