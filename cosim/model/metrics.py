"""Performance metrics of the paper's Section 5.

* ‖e_k‖₂² = ∫₀ᵀ |y_k(t) − r_k(t)|² dt on the L+1 communication points of the period, piecewise
  (``PeriodError``): the integrand is smooth only between the knots where the DAC's output jumps — the
  switch knot j, where θ̂[k] replaces the pre-arrival command (``cosim.plant.actuator``), and for a ZOH
  DAC every knot — so each smooth piece is integrated on its own by a closed Newton–Cotes rule of
  order 4 (``newton_cotes_weights``: Simpson's 1/3 rule on pairs of steps, the 3/8 rule on the last
  three of an odd count, the trapezoid for a piece of one step).  A piece starts from the right
  limit e(jτ⁺) = e(jτ⁻) + d (u(jτ⁺) − u(jτ⁻)) (feedthrough d; y on the grid is the left limit, see
  ``PeriodTrace``) and ends on the left limit.  Simpson's rule across a jump of u would put a kink
  (d = 0) or a jump (d ≠ 0) of the integrand inside a panel: at a delay of 0.098 s (switch knot 13
  of 800) the RMS was high by 1.4e-3 with the ``zero`` rule.  Order 4 holds where e is smooth between
  the jumps: an FOH or ideal DAC on a strictly proper plant.  For the paper's run (FOH, no switch) at
  the default L = 800 the error is below 1e-4 relative (8.6e-5 worst period; it falls as L⁻⁴; at
  L = 400 it is 1.4e-3), across a switch ≤ 4.6e-6 in the periods tested.  A ZOH DAC (y' jumps at every
  knot), or a feedthrough d ≠ 0 (y follows every change of u's slope), puts a kink in e at every knot,
  which samples on the knots cannot resolve: order 2, ≤ 5.4e-3 relative per period on the paper plant
  at L = 800 — more ``sim.steps_per_period`` if that matters (tests/model/test_period_error.py measures
  all of these against an independent fine-grid integral).
* RMS(e) = sqrt( (1/T_f) Σ_k ‖e_k‖₂² ),  T_f = T × (number of periods).
* ‖e_k‖ in dB = 20 log10 ‖e_k‖₂.
* ‖θ[k]‖₀ by convention ``complex`` (nonzero complex entries θ_m, m = −M..M; in the real basis the
  nonzero real coefficients) or ``parts`` (nonzero real parts plus nonzero imaginary parts,
  over m = −M..M; the same as ``complex`` in the real basis).  Average sparsity = mean over k.
"""
from __future__ import annotations

import numpy as np


def simpson_weights(n_steps: int, step: float) -> np.ndarray:
    """Weights w with ∫ f ≈ w · f(iτ), i = 0..n_steps (composite Simpson, n_steps even)."""
    if n_steps % 2:
        raise ValueError("Simpson's rule needs an even number of steps")
    w = np.ones(n_steps + 1)
    w[1:-1:2] = 4.0
    w[2:-1:2] = 2.0
    return w * (step / 3.0)


def newton_cotes_weights(n_steps: int, step: float) -> np.ndarray:
    """Weights of a closed composite rule of order 4 on n_steps equal steps (n_steps + 1 points): Simpson's
    1/3 rule on pairs of steps, and for an odd count ≥ 3 Simpson's 3/8 rule (3h/8 · (1, 3, 3, 1)) on the
    last three; one step is the trapezoid (order 2: nothing better from two points)."""
    if n_steps < 1:
        raise ValueError("a piece needs at least one step")
    if n_steps == 1:
        return np.array([0.5, 0.5]) * step
    w = np.zeros(n_steps + 1)
    pairs = n_steps - 3 if n_steps % 2 else n_steps
    if pairs:
        w[:pairs + 1] = simpson_weights(pairs, step)
    if n_steps % 2:
        w[pairs:] += np.array([3.0, 9.0, 9.0, 3.0]) * (step / 8.0)
    return w


class PeriodError:
    """‖e_k‖² = ∫₀ᵀ e(t)² dt of one period from e on the knots, piecewise at the DAC's jumps (module docstring).

    ``dac``: the loop's DAC; ``feedthrough``: the plant model's d, which turns a jump of u into a jump of y
    (y on the grid is the left limit).  Call with e = y − r on the knots, the trace's u and u_left, and the
    period's switch knot (0: no switch; ``DacOutput.switch``).  Weights are made once per switch knot.
    """

    def __init__(self, dac, feedthrough: float = 0.0):
        self.L, self.step, self.zoh = dac.steps_per_period, dac.step, dac.kind == "zoh"
        self.d = float(feedthrough)
        self._weights: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._sums: dict[int, np.ndarray] = {}

    def breaks(self, switch: int) -> list[int]:
        """The inner knots where a piece ends and the next begins."""
        if self.zoh:
            return list(range(1, self.L))
        return [switch] if 0 < switch < self.L else []

    def weights(self, switch: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(w_left, w_right): ∫ e² = w_left · e(iτ⁻)² + w_right · e(iτ⁺)² (read-only arrays)."""
        key = 0 if self.zoh else switch if 0 < switch < self.L else 0
        if key not in self._weights:
            w_left, w_right = np.zeros(self.L + 1), np.zeros(self.L + 1)
            edges = [0, *self.breaks(key), self.L]
            for a, b in zip(edges[:-1], edges[1:]):
                w = newton_cotes_weights(b - a, self.step)
                w_right[a] += w[0]                    # the piece starts from the right limit
                w_left[a + 1:b + 1] += w[1:]          # inside it e is continuous; it ends on the left limit
            w_left.flags.writeable = w_right.flags.writeable = False
            self._weights[key] = (w_left, w_right)
        return self._weights[key]

    def __call__(self, e: np.ndarray, u: np.ndarray, u_left: np.ndarray | None, switch: int = 0) -> float:
        e2 = e * e
        if self.d == 0.0:                  # e is continuous: one set of weights (the knots are disjoint sums)
            if switch not in self._sums:
                self._sums[switch] = np.add(*self.weights(switch))
            return float(self._sums[switch] @ e2)
        if u_left is None:
            raise ValueError("a plant with feedthrough d ≠ 0 needs the trace's u_left to integrate e across a jump")
        w_left, w_right = self.weights(switch)
        e_right = e + self.d * (np.asarray(u) - np.asarray(u_left))   # e(iτ⁺); e(0⁺) is e[0] (u_left[0] = u[0])
        return float(w_left @ e2 + w_right @ (e_right * e_right))


def nonzeros(theta: np.ndarray, convention: str = "parts") -> int:
    """‖θ‖₀ under the stated convention (module docstring)."""
    if convention == "parts" and np.iscomplexobj(theta):
        if theta.dtype == np.complex128 and theta.flags.c_contiguous:    # (Re, Im) pairs: one count
            return int(np.count_nonzero(theta.view(np.float64)))
        return int(np.count_nonzero(theta.real) + np.count_nonzero(theta.imag))
    if convention in ("parts", "complex"):
        return int(np.count_nonzero(theta))
    raise ValueError(f"unknown nonzero-count convention {convention!r}")


def nonzero_capacity(n_coeffs: int, convention: str, basis_kind: str) -> int:
    """The largest ‖θ‖₀ under the convention: N entries, or for the complex basis under 'parts' their real
    and imaginary parts, 2N − 1 (θ₀ is real for a real u: θ₋ₘ = conj θₘ)."""
    return 2 * n_coeffs - 1 if convention == "parts" and basis_kind == "complex" else n_coeffs


def to_db(norm: np.ndarray) -> np.ndarray:
    """20 log10 of a norm; −inf for an exact zero (no warning)."""
    norm = np.asarray(norm, dtype=float)
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(norm)


def rms(period_error_sq: np.ndarray, period: float) -> float:
    """RMS(e) over the periods given (T_f = period × count)."""
    n = len(period_error_sq)
    return float(np.sqrt(np.sum(period_error_sq) / (period * n))) if n else float("nan")
