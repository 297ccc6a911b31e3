"""Closed-loop stability of the L2-optimal loop (the paper's future work).

The L2 controller θ₂[k] = K₂ (r[k] − H x[k]), K₂ = (μ₂ I + GᵀG)⁻¹ Gᵀ (eq. l2opt), is linear, so with
the exact period map x[k+1] = A_T x[k] + Γ_T θ[k] the loop is the affine recursion

    x[k+1] = F x[k] + g[k],     F(μ₂) = A_T − Γ_T K₂(μ₂) H,     g[k] = Γ_T K₂ r[k],

stable iff the spectral radius ρ(F) < 1.  ``critical_mu2`` finds where ρ(F(μ₂)) crosses 1 by a
log-spaced scan followed by bisection on each bracket.  (F is the same in the complex and real
bases: they differ by a unitary change of coordinates.)
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ...model.basis import sample_times
from ...config import Config
from ...control.controller import data_weights, l2_gain
from ...model.lti import PeriodModel


class L2LoopMap:
    """F(μ₂) for a configuration (its plant, basis, grid, DAC and cost scaling)."""

    def __init__(self, cfg: Config, grid: str | None = None):
        from ...assemble import build_plant_model
        plant, basis, dac = build_plant_model(cfg)
        model = PeriodModel(plant, replace(dac, basis=replace(basis, kind="real")))
        times = sample_times(basis.period, basis.n_coeffs, grid or cfg["basis.grid"])
        # the L2 controller's data-term weight, as cosim.control.controller uses it
        self.weight = data_weights(cfg["control.cost_scale"], basis.period, basis.n_coeffs,
                                   cfg["control.samples"], grid or cfg["basis.grid"])[1]
        self.G, self.H = model.G(times), model.H(times)
        self.A_T, self.Gamma_T = model.A_T, model.Gamma_T
        # GᵀG = V Λ Vᵀ once: then K₂(μ₂) H = V diag(w / (μ₂ + wλ)) Vᵀ Gᵀ H for every μ₂, and
        # F(μ₂) = A_T − (Γ_T V) diag(·) (Vᵀ Gᵀ H) costs O(nN) instead of an N × N solve (a scan takes ~114)
        lam, V = np.linalg.eigh(self.G.T @ self.G)
        self._lam = np.maximum(lam, 0.0)              # GᵀG is positive semidefinite; rounding may dip below 0
        self._P, self._Q = self.Gamma_T @ V, V.T @ (self.G.T @ self.H)

    def F(self, mu2: float) -> np.ndarray:
        d = self.weight / (mu2 + self.weight * self._lam)
        return self.A_T - self._P @ (d[:, None] * self._Q)

    def F_by_solve(self, mu2: float) -> np.ndarray:
        """F(μ₂) through the controller's own gain (``l2_gain``): the reference ``F`` is checked against."""
        K2 = l2_gain(self.G, mu2, self.weight)
        return self.A_T - self.Gamma_T @ (K2 @ self.H)

    def spectral_radius(self, mu2: float) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.F(mu2)))))


def critical_mu2(loop: L2LoopMap, lo: float = 1e-8, hi: float = 1e2, scan: int = 81,
                 tol: float = 1e-6) -> list[float]:
    """Every μ₂ in [lo, hi] where ρ(F) crosses 1 (relative tolerance ``tol`` on μ₂)."""
    mus = np.logspace(np.log10(lo), np.log10(hi), scan)
    rho = np.array([loop.spectral_radius(m) for m in mus])
    crossings = []
    for a, b, ra, rb in zip(mus[:-1], mus[1:], rho[:-1], rho[1:]):
        if (ra - 1.0) * (rb - 1.0) > 0:
            continue
        fa = ra - 1.0
        while b / a - 1.0 > tol:
            mid = np.sqrt(a * b)
            fm = loop.spectral_radius(mid) - 1.0
            if fa * fm <= 0:
                b = mid
            else:
                a, fa = mid, fm
        crossings.append(float(np.sqrt(a * b)))
    return crossings


def radius_curve(loop: L2LoopMap, mus: np.ndarray) -> np.ndarray:
    return np.array([loop.spectral_radius(m) for m in mus])


def plot_radius(mus, curves, crossings, path: Path) -> None:
    """ρ(F) against μ₂ for each grid (log-log), the crossings of 1 dotted; written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for grid, rho in curves.items():
        ax.loglog(mus, rho, label=f"grid {grid}")
        for m in crossings[grid]:
            ax.axvline(m, ls=":", color=ax.lines[-1].get_color())
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("μ₂")
    ax.set_ylabel("spectral radius ρ(F)")
    ax.set_title("L2-optimal loop: x[k+1] = F x[k] + g")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
