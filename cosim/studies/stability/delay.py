"""Stability of the L2 loop when θ[k] acts only from an actuation delay d on (``cosim.model.delay``).

With θ_pre = P θ[k−1] played before d (the pre-arrival rule) and θ[k] after it, the period map is
x[k+1] = A_T x + (Γ_T − Γ_d) P θ[k−1] + Γ_d θ[k].  The L2 law is linear in what it is given:

* uncompensated (the paper's law, blind to the delay):  θ[k] = K₂ (r − H x[k]),  K₂ from G;
* compensated (``control.delay_compensation``):  θ[k] = K_d (r − Hx x[k] − known P θ[k−1]),
  K_d = (μ₂ I + w RᵀR)⁻¹ w Rᵀ with the rows R, Hx, known of ``DelayCompensation`` (window action/period).

So the loop is affine in the augmented state z[k] = (x[k], θ[k−1]):

    z[k+1] = F z[k] + g[k],   F = [[A_T − Γ_d K Hx,  (Γ_T − Γ_d) P − Γ_d K known P],
                                   [   − K Hx,      − K known P               ]]

(known = 0, Hx = H, K = K₂ without compensation), stable iff ρ(F) < 1.  With d = 0 the second column
vanishes and ρ(F) is the undelayed ρ(A_T − Γ_T K₂ H).  The delay is taken on the knot grid, where the
actuator switches (d = jτ).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ...config import Config
from ...control.controller import DelayCompensation, data_weights, l2_gain
from ...model.basis import sample_times
from ...model.lti import PeriodModel


class DelayedL2LoopMap:
    """F(μ₂, d) of the module docstring for a configuration (plant, basis, grid, DAC, cost scale, rule)."""

    def __init__(self, cfg: Config, window: str | None = None):
        from ...assemble import build_plant_model, control_settings
        plant, basis, dac = build_plant_model(cfg)
        self.dac = replace(dac, basis=replace(basis, kind="real"))
        self.model = PeriodModel(plant, self.dac)
        self.times = sample_times(basis.period, basis.n_coeffs, cfg["basis.grid"])
        self.weight = data_weights(cfg["control.cost_scale"], basis.period, basis.n_coeffs,
                                   cfg["control.samples"], cfg["basis.grid"])[1]
        settings = replace(control_settings(cfg), delay_window=window or cfg["control.delay_window"])
        self.compensation = DelayCompensation(self.model, settings, self.times)
        self.delayed, self.P = self.compensation.delayed, self.compensation.P
        self.G, self.H = self.compensation.G, self.compensation.H
        self.A_T, self.Gamma_T = self.model.A_T, self.model.Gamma_T
        self.nx, self.n = plant.n_states, basis.n_coeffs
        self._gamma: dict[int, np.ndarray] = {}

    def knots(self) -> np.ndarray:
        return self.dac.knot_times

    def F(self, mu2: float, j: int, compensated: bool) -> np.ndarray:
        """The augmented map for μ₂ and the switch at knot j (d = jτ)."""
        if j not in self._gamma:
            self._gamma[j] = self.delayed.Gamma_post(j * self.dac.step)
        Gd = self._gamma[j]
        if compensated and j > 0:
            maps = self.compensation.maps(j)
            K, Hx, known = l2_gain(maps.R, mu2, self.weight), maps.Hx, maps.known @ self.P
        else:
            K, Hx, known = l2_gain(self.G, mu2, self.weight), self.H, np.zeros((self.n, self.n))
        F = np.empty((self.nx + self.n, self.nx + self.n))
        F[:self.nx, :self.nx] = self.A_T - Gd @ K @ Hx
        F[:self.nx, self.nx:] = (self.Gamma_T - Gd) @ self.P - Gd @ K @ known
        F[self.nx:, :self.nx] = -K @ Hx
        F[self.nx:, self.nx:] = -K @ known
        return F

    def spectral_radius(self, mu2: float, j: int, compensated: bool) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.F(mu2, j, compensated)))))


def radius_vs_delay(loop: DelayedL2LoopMap, mu2: float, knots: np.ndarray, compensated: bool) -> np.ndarray:
    return np.array([loop.spectral_radius(mu2, int(j), compensated) for j in knots])


def largest_stable_delay(delays: np.ndarray, rho: np.ndarray) -> float | None:
    """The largest d of the scan such that every scanned delay up to d is stable (None: d = 0 is not)."""
    stable = rho < 1.0
    if not stable[0]:
        return None
    first_bad = np.flatnonzero(~stable)
    return float(delays[-1] if not first_bad.size else delays[first_bad[0] - 1])


def stable_intervals(knots: np.ndarray, rho: np.ndarray) -> list[tuple[int, int]]:
    """The stable set of a scan as (first knot, last knot) runs of consecutive scanned knots with ρ < 1."""
    out: list[tuple[int, int]] = []
    for j, r in zip(knots.tolist(), (rho < 1.0).tolist()):
        if r and out and out[-1][2]:
            out[-1] = (out[-1][0], j, True)
        else:
            out.append((j, j, r))
    return [(lo, hi) for lo, hi, ok in out if ok]


def delay_range(lo: int, hi: int, step: float) -> tuple[float, float]:
    """The delays d whose θ̂ switches at a knot in lo..hi (the first knot at or after d,
    ``cosim.model.delay.switch_knot``): d in (step·(lo − 1), step·hi], and d = 0 for knot 0 — returned as the
    closed range (low, high) rounded towards the inside: every printed d in it switches at one of those knots."""
    from ...model.delay import switch_knot
    digits = max(4, int(np.ceil(-np.log10(step))) + 2)
    scale = 10.0 ** digits
    L = hi + 1                                         # any bound ≥ hi: switch_knot clips at it
    low = 0.0 if lo == 0 else float(np.ceil(step * (lo - 1) * scale) / scale)
    while lo > 0 and switch_knot(low, step, L) < lo:   # the printed value itself must switch at lo or later
        low = round(low + 1.0 / scale, digits)
    high = float(np.floor(step * hi * scale) / scale)
    while high > 0 and switch_knot(high, step, L) > hi:
        high = round(high - 1.0 / scale, digits)
    return low, high


def plot_radius_vs_delay(path: Path, delays: np.ndarray, curves: dict[str, np.ndarray], mu2: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, rho in curves.items():
        ax.semilogy(delays, rho, label=label)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("actuation delay d [s]")
    ax.set_ylabel("spectral radius ρ(F)")
    ax.set_title(f"L2 loop with delay, μ₂ = {mu2:g}: z = (x[k], θ[k−1])")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
