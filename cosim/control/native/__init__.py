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

:class:`L1Period` runs a whole ℓ1 controller period in one call (sample draw from the controller's numpy
generator, Φ = U G, α, FISTA, basis conversion) in buffers allocated once: at the paper size the Python
and numpy calls around the kernel cost more than the kernel.  Its draws reimplement numpy's
``permutation`` and ``choice`` on the generator's C interface (``bit_generator.ctypes``); numpy does not
promise these algorithms across versions, so :func:`draws_match_numpy` checks them against the installed
numpy and the controller falls back to numpy's own calls if they differ.
"""
from __future__ import annotations

import ctypes
import functools
import operator
import subprocess
import threading
from pathlib import Path

import numpy as np

from ...cbuild import BuildError, build_shared

__all__ = ["L1Period", "available", "draws_match_numpy", "fista_native", "unavailable_reason", "work_size"]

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
    -8: "groups='complex' needs an odd number of coefficients N = 2M + 1 (theta_0 plus pairs) in each of its "
        "blocks, got N={N}",
    -9: "samples must be in 1..{n} and the sampler 'permutation' or 'choice', got K={K}, {sampler!r}",
}

_F64 = np.dtype(np.float64)
# A zero-length ctypes array over an ndarray's buffer is the cheapest way to pass its address
# (~0.2 µs against ~1 µs for ``arr.ctypes.data``); it needs a writable buffer.
_ADDRESS = (ctypes.c_char * 0).from_buffer
address = _ADDRESS  #: the same, for the callers of the raw L1Period functions

_lock = threading.Lock()
_kernel = None  # the ctypes function once loaded
_period = None  # the L1Period functions (a PyDLL view of the same library) once loaded
_reason: str | None = None  # why it cannot be loaded, once a build failed
_local = threading.local()  # per-thread scratch buffer


def _load():
    """Build and load the kernel once per process; remember the reason if that fails."""
    global _kernel, _period, _reason
    with _lock:
        if _kernel is None and _reason is None:
            try:
                path = str(build_shared(_SOURCE, _LIBS))
                fn = ctypes.CDLL(path).cosim_fista
                _period = _period_functions(ctypes.PyDLL(path))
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


def work_size(K: int, N: int) -> int:
    """Doubles of scratch cosim_fista needs: Φᵀ (K·N), θ and the iteration's vectors (3N + 3K)."""
    return K * N + 3 * N + 3 * K


def _work(size: int):
    """The address of the calling thread's scratch buffer of at least ``size`` doubles (work_size)."""
    buf = getattr(_local, "work", None)
    if buf is None or len(buf) < size:
        # The ctypes view keeps the ndarray's buffer alive; no need to hold the array itself.
        buf = _local.work = (ctypes.c_double * size).from_buffer(np.empty(size))
    return buf


def fista_native(Phi, alpha, mu: float, iterations: int, L: float,
                 theta0=None, groups: str = "real", blocks: int = 1) -> np.ndarray:
    """``iterations`` FISTA steps on ‖Φθ − α‖² + μ g(θ) from θ₀ (zeros if None), step 1/L.

    Drop-in for :func:`cosim.fista.fista` (groups "real": ℓ1; "complex": θ₀ plus √2-weighted pairs,
    N odd; ``blocks``: θ is that many such vectors end to end, a plan).  Inputs are converted to C-contiguous float64 only if needed.  Bad arguments raise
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
                  _GROUPS.get(groups, -1) * (int(blocks) if groups == "complex" else 1), _ADDRESS(theta),
                  _work(work_size(K, N)))
    if code:
        raise ValueError(_ERRORS[code].format(shape=Phi.shape, N=N, mu=mu, L=L, iterations=iterations,
                                              groups=groups))
    return theta


# -- one whole ℓ1 controller period (cosim_l1_* in fista.c) ---------------------------------------------
class _Context(ctypes.Structure):
    """cosim_l1_t of fista.c, field for field."""
    _fields_ = ([(f, ctypes.c_int32) for f in ("n", "N", "K", "iterations", "groups", "sampler", "warm",
                                             "out_complex", "skip_zero", "gather_phi")]
                + [(f, ctypes.c_double) for f in ("mu", "L", "weight")]
                + [(f, ctypes.c_void_p) for f in ("G", "GT", "hx", "ref", "bitgen", "idx", "scratch", "mark",
                                                  "built", "Phi", "PhiT", "alpha", "theta", "work")])


def _period_functions(lib) -> dict:
    """cosim_l1_sample/solve/period through ``PyDLL``: the GIL stays held for the few µs of a period, no
    hand-off to another thread and back.  (numpy's own draws also take the bit generator's lock; these do
    not: the generator is the controller's own.)"""
    p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    out = {}
    for name, args in (("sample", [p, i]), ("solve", [p, d, p]), ("period", [p, i, p])):
        fn = getattr(lib, f"cosim_l1_{name}")
        fn.argtypes, fn.restype = args, i
        out[name] = fn
    return out


_SAMPLERS = {"permutation": 0, "choice": 1}


class L1Period:
    """The preallocated state of one controller's ℓ1 periods, run by fista.c in one call per period.

    Per period k (``period(row, out)``, or ``sample(row)`` then ``solve(L, out)`` when L depends on Φ):
    draw i(1) < … < i(K) from ``rng``'s bit generator as ``rng.permutation(n)[:K]`` or
    ``rng.choice(n, K, replace=False)`` would (the same draws, so the generator ends in the same state),
    Φ = U G, α = U (w r[k] − H x[k]) (``weight`` w; H x[k] is put in :attr:`hx` by the caller, the
    reference block by :meth:`set_reference`), then ``iterations`` FISTA steps from θ[k−1] (``warm``) or
    0, θ[k] into :attr:`theta` (real coordinates) and ``out`` (complex coordinates if ``out_complex``).
    Buffers: :attr:`idx` (the samples), :attr:`phi` (Φ, if ``gather_phi``), :attr:`theta`.  Not for
    concurrent use (a controller is used by one thread).
    """

    def __init__(self, G, *, samples: int, sampler: str, mu: float, iterations: int, groups: str,
                 warm: bool, weight: float, L: float, rng: np.random.Generator, out_complex: bool,
                 gather_phi: bool):
        if _load() is None:
            raise RuntimeError(f"native FISTA kernel unavailable: {_reason}")
        self.G = np.ascontiguousarray(G, dtype=_F64)
        n, N = self.G.shape
        K = operator.index(samples)
        if not 1 <= K <= n or sampler not in _SAMPLERS or max(n, N, K) > _INT_MAX:
            raise ValueError(_ERRORS[-9].format(n=n, K=K, sampler=sampler))
        self.GT = np.ascontiguousarray(self.G.T)
        self.hx, self.idx, self.theta = np.zeros(n), np.zeros(K, dtype=np.int64), np.zeros(N)
        self.phi = np.zeros((K, N)) if gather_phi else None
        self._bufs = [np.zeros(5 * n + 8, dtype=np.int64), np.zeros(n, dtype=np.uint8), np.zeros(N, dtype=np.uint8),
                      np.zeros(N * K), np.zeros(K), np.zeros(2 * N + 3 * K)]
        scratch, mark, built, phit, alpha, work = (b.ctypes.data for b in self._bufs)
        self._ctx = c = _Context(
            n=n, N=N, K=K, iterations=operator.index(iterations), groups=_GROUPS.get(groups, -1),
            sampler=_SAMPLERS[sampler], warm=bool(warm), out_complex=bool(out_complex),
            skip_zero=bool(np.isfinite(self.G).all()), gather_phi=bool(gather_phi), mu=float(mu), L=float(L),
            weight=float(weight), G=self.G.ctypes.data, GT=self.GT.ctypes.data, hx=self.hx.ctypes.data,
            idx=self.idx.ctypes.data, scratch=scratch, mark=mark, built=built,
            Phi=None if self.phi is None else self.phi.ctypes.data, PhiT=phit, alpha=alpha,
            theta=self.theta.ctypes.data, work=work)
        self.address = ctypes.addressof(c)
        self._args = dict(shape=(K, N), N=N, n=n, K=K, mu=mu, iterations=iterations, groups=groups, sampler=sampler)
        self._ref = None
        self.set_generator(rng)
        # unchecked ctypes functions (first argument: ``address``) for a caller that guarantees the arguments
        self.raw_sample, self.raw_solve, self.raw_period = _period["sample"], _period["solve"], _period["period"]

    def set_generator(self, rng: np.random.Generator) -> None:
        """Draw from ``rng``'s bit generator (kept alive here)."""
        self._bit_generator = rng.bit_generator
        self._ctx.bitgen = rng.bit_generator.ctypes.bit_generator.value

    def set_reference(self, block: np.ndarray) -> None:
        """The reference block whose row ``row`` is r[k] at the n grid points (kept alive here)."""
        block = np.ascontiguousarray(block, dtype=_F64)
        if block.ndim != 2 or block.shape[1] != self._ctx.n:
            raise ValueError(f"reference block must have {self._ctx.n} columns, got shape {block.shape}")
        self._ref, self._ctx.ref, self._rows = block, block.ctypes.data, block.shape[0]

    def fail(self, code: int, L: float | None = None):
        """Raise the ValueError for a nonzero return code of a raw call."""
        raise ValueError(_ERRORS[code].format(L=self._ctx.L if L is None else L, **self._args))

    def _check_row(self, row: int) -> None:
        if self._ref is None or not 0 <= row < self._rows:
            raise ValueError(f"reference row {row} outside the block set (set_reference)")

    def sample(self, row: int) -> None:
        self._check_row(row)
        code = self.raw_sample(self.address, row)
        if code:
            self.fail(code)

    def solve(self, L: float, out: np.ndarray) -> None:
        self._check_out(out)
        code = self.raw_solve(self.address, L, _ADDRESS(out))
        if code:
            self.fail(code, L)

    def period(self, row: int, out: np.ndarray) -> None:
        """One period with the constant L of the constructor."""
        self._check_row(row)
        self._check_out(out)
        code = self.raw_period(self.address, row, _ADDRESS(out))
        if code:
            self.fail(code)

    def _check_out(self, out: np.ndarray) -> None:
        dtype = np.complex128 if self._ctx.out_complex else _F64
        if out.dtype != dtype or out.shape != (self._ctx.N,) or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous {np.dtype(dtype)} array of shape ({self._ctx.N},)")


@functools.lru_cache(maxsize=64)
def draws_match_numpy(n: int, K: int, sampler: str, seed: int = 20240917, periods: int = 4) -> bool:
    """Whether the kernel draws what this numpy draws (``permutation(n)[:K]`` or ``choice(n, K,
    replace=False)``, sorted) and leaves the generator in the same state: the check a controller makes
    before it takes its samples from the kernel (a numpy that changed its algorithms fails it)."""
    if not available():
        return False
    ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
    try:
        p = L1Period(np.zeros((n, 1)), samples=K, sampler=sampler, mu=0.0, iterations=0, groups="real",
                     warm=False, weight=1.0, L=1.0, rng=ours, out_complex=False, gather_phi=False)
    except ValueError:      # K outside 1..n, an unknown sampler
        return False
    p.set_reference(np.zeros((1, n)))
    for _ in range(periods):
        p.sample(0)
        want = theirs.permutation(n)[:K] if sampler == "permutation" else theirs.choice(n, K, replace=False)
        if not np.array_equal(p.idx, np.sort(want)):
            return False
    return ours.bit_generator.state == theirs.bit_generator.state
