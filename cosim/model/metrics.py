"""Performance metrics of the paper's Section 5.

* ‖e_k‖₂² = ∫₀ᵀ |y_k(t) − r_k(t)|² dt, by composite Simpson on the L+1 communication points of the
  period (L even).  For the paper's run at the default L = 800 the quadrature error of this
  integral is below 1e-4 relative (8.6e-5 worst period; it falls as L⁻⁴; at L = 400 it is 1.4e-3).
  tests/test_loop.py measures it against a 16× finer grid.  At a knot iτ, i ≥ 1, y is the left
  limit (the value at the end of the step), so a discontinuous y (ZOH with d ≠ 0) integrates alike
  on every plant path.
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


def nonzeros(theta: np.ndarray, convention: str = "parts") -> int:
    """‖θ‖₀ under the stated convention (module docstring)."""
    if convention == "parts" and np.iscomplexobj(theta):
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
