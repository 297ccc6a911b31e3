"""What a sweep's worker process does before its first point: one BLAS thread, and Ctrl-C left to the parent.

Why one thread: a run makes thousands of tiny LAPACK calls, which a multi-threaded OpenBLAS only slows
with hand-offs, and W workers × W threads oversubscribe the cores.  ``OPENBLAS_NUM_THREADS`` and its
siblings act only when set before numpy is imported, so the process pool (spawn context: a fresh
interpreter) runs ``init_pool_worker`` before anything imports numpy, and this module imports nothing
heavy.  A process that has numpy already (a Dask worker; a pool whose parent's ``__main__`` imports numpy)
gets the same through the loaded OpenBLAS's own ``openblas_set_num_threads``.  ``blas_threads`` reads
the count back from the library, which is how the tests check it.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from typing import Iterator

THREAD_VARIABLES = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                    "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}
#: how the OpenBLAS builds name their thread functions (numpy's wheels: scipy-openblas, 64-bit ints)
_GET = ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads")
_SET = ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads")

#: what ``single_threaded`` found in this process: was numpy imported before it ran?
state: dict[str, object] = {}


def init_pool_worker() -> None:
    """The process pool's initializer: Ctrl-C goes to the parent (which stops the pool), one BLAS thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_threaded()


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


def single_threaded() -> None:
    """One BLAS thread in this process (idempotent and cheap after the first call)."""
    if state:
        return
    os.environ.update(THREAD_VARIABLES)
    state["numpy_before"] = "numpy" in sys.modules
    if state["numpy_before"]:
        for lib in _openblas_libraries():
            fn = _symbol(lib, _SET)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn(1)


def _openblas_libraries() -> list[ctypes.CDLL]:
    """The OpenBLAS shared libraries this process has loaded (Linux: from /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    out = []
    for p in sorted(paths):
        try:
            out.append(ctypes.CDLL(p))
        except OSError:
            pass
    return out


def _symbol(lib: ctypes.CDLL, names: tuple[str, ...]):
    for name in names:
        fn = getattr(lib, name, None)
        if fn is not None:
            return fn
    return None


def blas_threads() -> int | None:
    """The thread count of the OpenBLAS numpy uses (imports numpy), or None when it cannot be read."""
    import numpy  # noqa: F401 - loads the library
    for lib in _openblas_libraries():
        fn = _symbol(lib, _GET)
        if fn is not None:
            fn.restype = ctypes.c_int
            return int(fn())
    return None


def probe() -> dict[str, object]:
    """What a worker reports before a sweep runs there: its cosim version and BLAS threads."""
    single_threaded()
    from ..record.metadata import versions
    return {"versions": versions(), "blas_threads": blas_threads(), "numpy_before": state["numpy_before"],
            "pid": os.getpid()}
