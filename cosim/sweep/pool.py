"""The local process pool: ``concurrent.futures.ProcessPoolExecutor`` in the *spawn* context, one BLAS thread per
worker, a dead worker's items run again one at a time (``cosim.sweep.engine`` describes the interface)."""
from __future__ import annotations

from collections import deque
from typing import Any

from .base import Engine, WorkerDied, check_choice, local_cores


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
