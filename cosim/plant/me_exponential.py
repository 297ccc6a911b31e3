"""Knot steps of a hold DAC by the exponential Rosenbrock–Euler method, for Model Exchange FMUs without event
indicators: one step per knot interval, exact for a linear time-invariant model, checked on every step.

On a knot interval [tᵢ, tᵢ + h] the hold DAC's input is affine, u(t) = v + s (t − tᵢ) (s = 0 for ZOH).
Linearised at (tᵢ, xᵢ, v),

    ẋ ≈ f₀ + J (x − xᵢ) + b (u(t) − v),   f₀ = f(tᵢ, xᵢ, v),  J = ∂f/∂x,  b = ∂f/∂u,

has the exact solution

    x(tᵢ + h) = xᵢ + h φ₁(hJ) f₀ + h² φ₂(hJ) b s,   φ₁(z) = (eᶻ − 1)/z,  φ₂(z) = (eᶻ − 1 − z)/z²

(Hochbruck & Ostermann 2010, "Exponential integrators", Acta Numerica 19, §2.4; the φ matrices from the
exponential of the block matrix h[[J, I, 0], [0, 0, I], [0, 0, 0]], whose first block row is
[e^{hJ}, hφ₁(hJ), h²φ₂(hJ)], Van Loan 1978).  For ẋ = Ax + Bu the step is exact whatever h: the FMU's own
knots are the only points the master has to visit.

**The check.**  The defect of the linearisation at the step's end, δ = f(tᵢ + h, x_end, u_end) − (f₀ + J Δx + b s h),
is measured on every step (the evaluation the output read needs anyway).  δ(tᵢ) = 0 and, for an autonomous f,
δ'(tᵢ) = 0 too, so δ grows like t²; an explicit time dependence makes it grow like t.  The local error
e(h) = ∫ e^{J(h−σ)} δ(σ) dσ is estimated as h‖δ‖/2 (the linear case's bound, conservative for the quadratic) and
must pass CVODE's own test: ‖e / (rtol |x| + atol)‖_RMS ≤ 1, at ``plant.rtol`` / ``plant.atol``.  A step that
fails (or ends where the FMU discards the evaluation) is retried once with J and b taken afresh at (tᵢ, xᵢ); if
it fails again — the model is too nonlinear for one step per knot at that tolerance, or J's differences land where
the FMU discards — the interval goes to CVODE (``fmu_me``) and so do the next periods, for a back-off that
doubles at each such failure.

J and b are central differences (2n + 2 evaluations, truncation-free for an affine f, rounding ≈ ε^{2/3}),
kept while the steps pass: an LTI model pays them once.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .cvode import DISCARD

#: ε^{1/3}: the central difference's increment, relative
_DQ = np.finfo(float).eps ** (1 / 3)
#: a step size within this relative distance of a cached one uses its φ matrices
_SAME_H = 1e-12


class KnotExponential:
    """The exponential knot steps of one ``MeMaster`` (its C kernel evaluates f; see the module docstring)."""

    def __init__(self, master):
        self.me, self.kernel = master, master.kernel
        self.n = master.n
        self.rtol, self.atol = master.plant.rtol, master.plant.atol
        self.J = self.b = None
        self._phis: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.backoff, self.skip = 1, 0          # periods left on CVODE after a failure, and the next back-off
        self.steps = self.rejected = self.fallbacks = self.jacobians = 0
        self._x, self._dx = np.empty(self.n), np.empty(self.n)      # the C call's buffers, addresses taken once
        self._x_at, self._dx_at = self._x.ctypes.data, self._dx.ctypes.data

    # -- evaluations ------------------------------------------------------------------------------
    def f(self, t: float, x: np.ndarray, u: float, want_y: bool = False, completed: bool = False) -> np.ndarray:
        self.kernel.hold(u, 0.0, t)
        self._x[:] = x
        self.kernel.f(t, self._x_at, self._dx_at, want_y, completed)
        return self._dx.copy()

    def jacobian(self, t: float, x: np.ndarray, u: float) -> None:
        """J = ∂f/∂x and b = ∂f/∂u at (t, x, u) by central differences."""
        n = self.n
        J = np.empty((n, n))
        scale = max(float(np.max(np.abs(x))), 1.0)     # not |x_j| alone: a state at 0 would get a rounding-sized step
        for j in range(n):
            d = _DQ * max(abs(x[j]), scale)
            xp, xm = x.copy(), x.copy()
            xp[j] += d
            xm[j] -= d
            J[:, j] = (self.f(t, xp, u) - self.f(t, xm, u)) / (2 * d)
        d = _DQ * max(abs(u), 1.0)
        self.b = (self.f(t, x, u + d) - self.f(t, x, u - d)) / (2 * d)
        self.J = J
        self._phis.clear()
        self.jacobians += 1

    def phis(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(h φ₁(hJ), h² φ₂(hJ) b), cached by h for the current J and b."""
        for key, value in self._phis.items():
            if abs(key - h) <= _SAME_H * h:
                return value
        n = self.n
        M = np.zeros((3 * n, 3 * n))
        M[:n, :n] = self.J * h
        M[:n, n:2 * n] = np.eye(n) * h
        M[n:2 * n, 2 * n:] = np.eye(n) * h
        E = expm(M)
        value = (E[:n, n:2 * n].copy(), E[:n, 2 * n:] @ self.b)
        self._phis[h] = value
        return value

    # -- one knot interval ------------------------------------------------------------------------
    def step(self, t: float, h: float, x: np.ndarray, v: float, s: float, f0: np.ndarray,
             want_completed: bool) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(x_end, f_end, y_end) of the interval [t, t + h] from (x, f₀ = f(t, x, v)), or None if the check
        fails; the FMU is left at the step's end."""
        P1, P2b = self.phis(h)
        x_end = x + P1 @ f0 + P2b * s
        try:
            f_end = self.f(t + h, x_end, v + s * h, want_y=True, completed=want_completed)
        except Exception as err:  # noqa: BLE001 - fmpy's FMICallException; discard means "try a smaller step"
            if getattr(err, "status", None) == DISCARD:     # rejected, as CVODE rejects it
                self.kernel.d.status = 0
                self.rejected += 1
                return None
            raise
        defect = f_end - (f0 + self.J @ (x_end - x) + self.b * (s * h))
        r = (0.5 * h) * defect / (self.rtol * np.maximum(np.abs(x_end), np.abs(x)) + self.atol)
        if not float(r @ r) <= self.n:            # RMS ≤ 1; also False for NaN
            self.rejected += 1
            return None
        self.steps += 1
        return x_end, f_end, self.kernel.d.y

    def knots(self, first: int, count: int, t0: float, tau: float, values: np.ndarray, slopes: np.ndarray,
              x: np.ndarray, f0: np.ndarray | None, u_prev: float | None, want_completed: bool):
        """``step`` over knots first .. first + count − 1 of a hold program in one C call (``cosim_me_knots``, the
        same arithmetic), until one fails its check or completedIntegratorStep asks for an event:
        (knots done, why, x, f0 or None, u_prev, y at each done knot's end); why as the C function's."""
        import ctypes
        n = self.n
        P1, P2b = self.phis(tau)
        P1 = np.ascontiguousarray(P1)
        J = np.ascontiguousarray(self.J)
        xb = np.array(x, dtype=float)
        fb = np.zeros(n) if f0 is None else np.array(f0, dtype=float)
        valid, up, why = ctypes.c_int(f0 is not None), ctypes.c_double(u_prev or 0.0), ctypes.c_int()
        ys, work = np.empty(count), np.empty(3 * n)
        lib = self.kernel.lib
        k = lib.cosim_me_knots(self.kernel._ptr, first, count, t0, tau, values.ctypes.data, slopes.ctypes.data,
                               P1.ctypes.data, P2b.ctypes.data, J.ctypes.data, self.b.ctypes.data, self.rtol,
                               self.atol, xb.ctypes.data, fb.ctypes.data, ctypes.byref(valid), ctypes.byref(up),
                               ys.ctypes.data, want_completed, work.ctypes.data, ctypes.byref(why))
        self.steps += k
        if why.value == 1:
            self.rejected += 1
        if why.value == -1:
            raise self.kernel.failure()
        return k, why.value, xb, fb if valid.value else None, up.value, ys[:k]

    def at_offsets(self, t: float, x: np.ndarray, v: float, s: float, f0: np.ndarray,
                   offsets: list[float]) -> list[float]:
        """y at t + o for the offsets o inside an accepted step (the identification's extra times)."""
        ys = []
        for o in offsets:
            P1, P2b = self.phis(o)
            xo = x + P1 @ f0 + P2b * s
            self.f(t + o, xo, v + s * o, want_y=True)
            ys.append(self.kernel.d.y)
        return ys

    # -- whether to try -----------------------------------------------------------------------------
    def begin_period(self) -> bool:
        """A period begins: whether it may take exponential steps — False while a back-off after a failure
        lasts, and this call counts that period off it (so ask once per period)."""
        if self.skip:
            self.skip -= 1
            return False
        return True

    def failed(self) -> None:
        """Fresh J and b did not pass: CVODE for the rest of this period and the next ``backoff`` periods."""
        self.fallbacks += 1
        self.skip, self.backoff = self.backoff, min(2 * self.backoff, 64)
