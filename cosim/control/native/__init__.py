"""Native FISTA kernel: ``cosim/control/native/fista.c`` compiled on first use and called through ctypes.

Same problem, iteration and contract as :func:`cosim.fista.fista` (Beck & Teboulle 2009, step 1/L,
y₁ = θ₀, t₁ = 1):

    θ_k     = prox_{g/L}( y_k − 2Φᵀ(Φy_k − α)/L )
    t_{k+1} = (1 + √(1 + 4 t_k²)) / 2
    y_{k+1} = θ_k + ((t_k − 1)/t_{k+1}) (θ_k − θ_{k−1})

At the paper's size the numpy version is dominated by per-ufunc overhead; the kernel does the whole
loop in one call.  The shared library is built and cached by ``cosim.cbuild``.  Without a working compiler
:func:`available` is False (reason in :func:`unavailable_reason`) and :func:`fista_native` raises
RuntimeError; importing this module never builds or fails.

Thread safety: the build is guarded by a lock and the scratch buffer is per thread, so concurrent
calls are safe (ctypes releases the GIL during the kernel).
"""
from __future__ import annotations

import ctypes
import operator
import subprocess
import threading
from pathlib import Path

import numpy as np

from ...cbuild import BuildError, build_shared

__all__ = ["available", "fista_native", "unavailable_reason"]

_SOURCE = Path(__file__).with_name("fista.c")
_LIBS = ("-lm",)

_GROUPS = {"real": 0, "complex": 1}
_INT_MAX = 2**31 - 1
# Return codes of cosim_fista (enum in fista.c); -1 (NULL pointer) cannot arise from this wrapper.
_ERRORS = {
    -2: "Phi needs at least one row (K >= 1), got shape {shape}",
    -3: "Phi needs at least one column (N >= 1), got shape {shape}",
    -4: "L must be finite and > 0, got {L!r}",
    -5: "mu must be finite and >= 0, got {mu!r}",
    -6: "iterations must be >= 0, got {iterations!r}",
    -7: "groups must be 'real' or 'complex', got {groups!r}",
    -8: "groups='complex' needs an odd number of coefficients N = 2M + 1 (theta_0 plus pairs), got N={N}",
}

_F64 = np.dtype(np.float64)
# A zero-length ctypes array over an ndarray's buffer is the cheapest way to pass its address
# (~0.2 µs against ~1 µs for ``arr.ctypes.data``); it needs a writable buffer.
_ADDRESS = (ctypes.c_char * 0).from_buffer

_lock = threading.Lock()
_kernel = None  # the ctypes function once loaded
_reason: str | None = None  # why it cannot be loaded, once a build failed
_local = threading.local()  # per-thread scratch buffer


def _load():
    """Build and load the kernel once per process; remember the reason if that fails."""
    global _kernel, _reason
    with _lock:
        if _kernel is None and _reason is None:
            try:
                fn = ctypes.CDLL(str(build_shared(_SOURCE, _LIBS))).cosim_fista
            except BuildError as exc:
                _reason = str(exc)
            except (OSError, subprocess.SubprocessError) as exc:  # unwritable cache, timeout, bad .so
                _reason = f"{type(exc).__name__}: {exc}"
            else:
                p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
                fn.argtypes = [p, i, i, p, d, d, i, p, i, p, p]
                fn.restype = i
                _kernel = fn
    return _kernel


def available() -> bool:
    """True if the kernel is built and loaded (builds it on the first call)."""
    return _load() is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False, or None if the kernel loaded."""
    _load()
    return _reason


def _as_f64(a) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array, copied only if it is not one already
    (read-only arrays are copied too: ``_ADDRESS`` needs a writable buffer)."""
    a = np.ascontiguousarray(a, dtype=_F64)
    return a if a.flags.writeable else a.copy()


def _work(size: int):
    """The address of the calling thread's scratch buffer of at least ``size`` doubles (3N + K)."""
    buf = getattr(_local, "work", None)
    if buf is None or len(buf) < size:
        # The ctypes view keeps the ndarray's buffer alive; no need to hold the array itself.
        buf = _local.work = (ctypes.c_double * size).from_buffer(np.empty(size))
    return buf


def fista_native(Phi, alpha, mu: float, iterations: int, L: float,
                 theta0=None, groups: str = "real") -> np.ndarray:
    """``iterations`` FISTA steps on ‖Φθ − α‖² + μ g(θ) from θ₀ (zeros if None), step 1/L.

    Drop-in for :func:`cosim.fista.fista` (groups "real": ℓ1; "complex": θ₀ plus √2-weighted pairs,
    N odd).  Inputs are converted to C-contiguous float64 only if needed.  Bad arguments raise
    ValueError; a missing compiler or failed build raises RuntimeError.
    """
    kernel = _kernel or _load()
    if kernel is None:
        raise RuntimeError(f"native FISTA kernel unavailable: {_reason}. Install a C compiler "
                           "(e.g. `apt-get install gcc`) or set $CC, or use cosim.fista.fista.")
    Phi = _as_f64(Phi)
    alpha = _as_f64(alpha)
    if Phi.ndim != 2:
        raise ValueError(f"Phi must be a K×N matrix, got shape {Phi.shape}")
    K, N = Phi.shape
    if alpha.shape != (K,):
        raise ValueError(f"alpha must have shape ({K},) to match Phi {Phi.shape}, got {alpha.shape}")
    if theta0 is not None:
        theta0 = _as_f64(theta0)
        if theta0.shape != (N,):
            raise ValueError(f"theta0 must have shape ({N},) to match Phi {Phi.shape}, got {theta0.shape}")
        theta0 = _ADDRESS(theta0)
    iterations = operator.index(iterations)
    if max(K, N, iterations) > _INT_MAX:
        raise ValueError(f"Phi shape {Phi.shape} and iterations={iterations} must fit a C int")
    theta = np.empty(N)
    code = kernel(_ADDRESS(Phi), K, N, _ADDRESS(alpha), float(mu), float(L), iterations, theta0,
                  _GROUPS.get(groups, -1), _ADDRESS(theta), _work(3 * N + K))
    if code:
        raise ValueError(_ERRORS[code].format(shape=Phi.shape, N=N, mu=mu, L=L, iterations=iterations,
                                              groups=groups))
    return theta
