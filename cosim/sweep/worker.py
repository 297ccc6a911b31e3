"""What a sweep's worker process does before its first point: one BLAS thread, and Ctrl-C left to the parent.

Why one thread (``cosim.blas``): tiny LAPACK calls gain nothing from threads, W workers × W threads
oversubscribe the cores, and every engine then computes the same bits.  The process pool (spawn context: a
fresh interpreter) runs ``init_pool_worker`` before anything imports numpy, and this module imports nothing
heavy; a process that has numpy already (a Dask worker) gets the same through the loaded OpenBLAS.
"""
from __future__ import annotations

import contextlib
import importlib
import os
import signal
import threading
from typing import Iterator

# ``state``: what ``single_threaded`` found in this process, read by the probe and the tests
from ..blas import THREAD_VARIABLES, blas_threads, single_threaded, state  # noqa: F401

#: what a worker's first point imports (≈ 0.25 s): a worker started ahead of the sweep imports them while the
#: sweep is still being prepared (``warm``; a LocalCluster's forkserver, ``cosim.sweep.engine``), not in its first task
POINT_MODULES = ("cosim.sweep.point", "cosim.config", "cosim.assemble", "cosim.loop", "cosim.network.channel",
                 "cosim.open_loop_cache")


def init_pool_worker(temp_root: str | None = None) -> None:
    """The process pool's initializer: Ctrl-C goes to the parent (which stops the pool), one BLAS thread, and
    ``temp_root`` (the pool's, removed by the parent when the pool closes) as this process's temporary
    directory — an FMU's extraction is cleaned up even when a native crash kills the worker before it could."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_threaded()
    if temp_root:
        import os
        import tempfile
        tempfile.tempdir = temp_root
        os.environ["TMPDIR"] = temp_root        # and the worker's own child processes


def warm(_: object = None) -> None:
    """One BLAS thread and ``POINT_MODULES`` imported in this worker (a task the local pool runs once in each of
    its workers when it is started ahead).  A module that fails to import is left to the first point to report."""
    single_threaded()
    for name in POINT_MODULES:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - the point that needs it says what is wrong, as its row
            pass


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C held off for a block (on the main thread; elsewhere a no-op).  Processes started inside it
    inherit the ignored SIGINT (it survives exec, and Python then installs no handler of its own), so a
    terminal's Ctrl-C reaches this process only, which stops them itself."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def probe() -> dict[str, object]:
    """What a worker reports before a sweep runs there: its cosim version and BLAS threads."""
    single_threaded()
    from ..record.metadata import versions
    return {"versions": versions(), "blas_threads": blas_threads(), "numpy_before": state["numpy_before"],
            "pid": os.getpid()}
