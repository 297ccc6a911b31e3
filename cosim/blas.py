"""One BLAS thread in this process: the same numbers on every engine, and no hand-offs in tiny calls.

A run makes thousands of tiny LAPACK calls (2×2 expm, 101×101 solves), which a multi-threaded OpenBLAS
only slows with hand-offs; and a multi-threaded OpenBLAS rounds some products differently from a
single-threaded one, which a near-inverse (the L2 law at small μ₂) or a diverging run amplifies past the
last digit of a report.  Every place that runs a study's or a sweep's points — pool and Dask workers
(``cosim.sweep.worker``) and the studies' runs made here one at a time (``cosim.studies.runs``) — calls
``single_threaded`` first, so their files are the same whatever ``OPENBLAS_NUM_THREADS`` the user set.

``OPENBLAS_NUM_THREADS`` and its siblings act only when set before numpy is imported; a process that has
numpy already gets the same through the loaded OpenBLAS's own ``openblas_set_num_threads``.
``blas_threads`` reads the count back from the library, which is how the tests check it.
"""
from __future__ import annotations

import ctypes
import os
import sys

THREAD_VARIABLES = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                    "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}
#: how the OpenBLAS builds name their thread functions (numpy's wheels: scipy-openblas, 64-bit ints)
_GET = ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads")
_SET = ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads")

#: what ``single_threaded`` found in this process: was numpy imported before it ran?
state: dict[str, object] = {}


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
