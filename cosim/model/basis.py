"""Band-limited basis V_M and the Nyquist sample grid of one control period.

Paper, eq. (exp):  ψ_m(t) = exp(j ω_m t) / √T,  ω_m = 2π m / T,  m = −M..M,  N = 2M + 1.

Two equivalent coordinate systems for the control vector θ ∈ (coefficients of u_k ∈ V_M):

* ``complex`` — the paper's: θ ∈ C^N, array position j ↔ m = j − M.  A real u_k means θ is
  conjugate-symmetric, θ_{−m} = conj(θ_m), θ_0 ∈ R.
* ``real`` — the orthonormal cos/sin basis: position 0 is 1/√T, positions 2m−1 and 2m are
  √(2/T) cos(ω_m t) and √(2/T) sin(ω_m t).  Then a_m = √2 Re θ_m and b_m = −√2 Im θ_m, a unitary
  change of coordinates (``complex_to_real`` / ``real_to_complex``).

The controller works in the real coordinates (u stays real by construction) and reports θ in the
configured basis.  Sample grid t_n (paper: t_n = (n−1)/f_M, f_M = 2M/T, so h = T/(N−1)):

* ``closed`` — t_n = (n−1) T/(N−1), n = 1..N, includes t = T (as written in the paper);
* ``open``   — t_n = (n−1) T/N, the grid stops short of T (the reading [0, T)).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

BASIS_KINDS = ("complex", "real")
_INV_SQRT2 = 1.0 / np.sqrt(2.0)
_SQRT2 = float(np.sqrt(2.0))
GRID_KINDS = ("closed", "open")


@dataclass(frozen=True)
class Basis:
    """The basis {ψ_m} of V_M on one period ``period`` = T with ``harmonics`` = M."""

    period: float
    harmonics: int
    kind: str = "complex"

    @property
    def n_coeffs(self) -> int:
        return 2 * self.harmonics + 1

    @cached_property
    def omegas(self) -> np.ndarray:
        """ω_m for m = 0..M (rad/s)."""
        return 2.0 * np.pi * np.arange(self.harmonics + 1) / self.period

    def half_complex(self, t: np.ndarray) -> np.ndarray:
        """ψ_m(t) for m = 0..M, shape (len(t), M+1). The negative m are the conjugates."""
        t = np.asarray(t, dtype=float)
        return np.exp(1j * np.outer(t, self.omegas)) / np.sqrt(self.period)

    def columns_from_half(self, half: np.ndarray) -> np.ndarray:
        """Assemble the N columns of a linear real-system response from its m = 0..M responses.

        ``half[..., m]`` is the (complex) response to ψ_m.  A real LTI map commutes with Re and Im, so
        the response to ψ_{−m} = conj(ψ_m) is conj(half[..., m]) and the responses to the real basis
        functions √2 Re ψ_m, √2 Im ψ_m are √2 Re half[..., m], √2 Im half[..., m].
        """
        M = self.harmonics
        if self.kind == "complex":
            neg = np.conj(half[..., :0:-1])  # m = −M..−1
            return np.concatenate([neg, half], axis=-1)
        out = np.empty(half.shape[:-1] + (self.n_coeffs,), dtype=float)
        out[..., 0] = half[..., 0].real
        out[..., 1::2] = np.sqrt(2.0) * half[..., 1:].real
        out[..., 2::2] = np.sqrt(2.0) * half[..., 1:].imag
        assert out.shape[-1] == 2 * M + 1
        return out

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Matrix Ψ with Ψ[i, j] = ψ_j(t_i) in this basis's coordinates."""
        return self.columns_from_half(self.half_complex(t))

    def synthesize(self, theta: np.ndarray, t: np.ndarray) -> np.ndarray:
        """u(t) = Σ_m θ_m ψ_m(t) (eq. Psi), real."""
        u = self.evaluate(t) @ theta
        return np.real(u) if np.iscomplexobj(u) else u


def complex_to_real(theta: np.ndarray) -> np.ndarray:
    """Conjugate-symmetric θ ∈ C^N (positions m+M) → real cos/sin coefficients (unitary)."""
    theta = np.asarray(theta)
    M = (theta.shape[-1] - 1) // 2
    pos = theta[..., M:]
    out = np.empty(theta.shape, dtype=float)
    out[..., 0] = pos[..., 0].real
    np.multiply(pos[..., 1:].real, _SQRT2, out=out[..., 1::2])       # √2·Re, −√2·Im: the products exactly
    np.multiply(pos[..., 1:].imag, -_SQRT2, out=out[..., 2::2])
    return out


def real_coordinates(theta: np.ndarray, kind: str) -> np.ndarray:
    """θ in the real cos/sin coordinates, whichever basis ``kind`` it is given in."""
    return complex_to_real(theta) if kind == "complex" else np.asarray(theta, dtype=float)


def real_to_complex(a: np.ndarray) -> np.ndarray:
    """Real cos/sin coefficients → conjugate-symmetric θ ∈ C^N (inverse of ``complex_to_real``)."""
    a = np.asarray(a, dtype=float)
    M = (a.shape[-1] - 1) // 2
    out = np.empty(a.shape, dtype=complex)
    out.real[..., M] = a[..., 0]
    out.imag[..., M] = 0.0
    np.multiply(a[..., 1::2], _INV_SQRT2, out=out.real[..., M + 1:])
    np.multiply(a[..., 2::2], -_INV_SQRT2, out=out.imag[..., M + 1:])
    out.real[..., :M] = out.real[..., :M:-1]
    np.negative(out.imag[..., :M:-1], out=out.imag[..., :M])
    return out


def sample_times(period: float, n_coeffs: int, grid: str = "closed") -> np.ndarray:
    """The Nyquist grid t_1..t_N on one period (see module docstring for the two readings)."""
    n = np.arange(n_coeffs)
    if grid == "closed":
        return n * (period / (n_coeffs - 1))
    if grid == "open":
        return n * (period / n_coeffs)
    raise ValueError(f"grid must be one of {GRID_KINDS}, got {grid!r}")
