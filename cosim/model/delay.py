"""Period maps when θ[k] takes over from an earlier command at an instant d of the period.

The actuator plays a pre-arrival vector θ_pre until θ̂[k] has arrived, then θ[k] (DESIGN: time on the wire
is time at the plant).  Both go through the same DAC Ψ, so the period's input is

    u_k(t) = Ψθ_pre(t) + 1[t > d] Ψ(θ − θ_pre)(t),

and by linearity, for t ∈ [0, T] (``PeriodModel`` gives H, G, A_T, Γ_T, and x_full(t) = ``state(t)``,
the state the full program of each basis function reaches from zero state):

    y(t)   = H(t) x[k] + G(t) θ_pre + G_d(t) (θ − θ_pre),        x[k+1] = A_T x[k] + Γ_T θ_pre + Γ_d (θ − θ_pre)

    G_d(t) = G(t) − cᵀ e^{A(t−d)} x_full(d)   for t > d,     G_d(t) = 0   for t ≤ d  (d > 0),
    Γ_d    = Γ_T − e^{A(T−d)} x_full(d),

because a program switched on at d is the full program minus the free response of the state the full
program had reached at d (its input before d is the part removed; after d the inputs agree).  At t = d
the output is the left limit, as at every knot (``Dac.segment_of``): the new command has not yet acted.
d = 0 gives G_d = G and Γ_d = Γ_T (no delay); d = T gives G_d = 0 on [0, T] and Γ_d = 0.
``G_prev = G − G_d`` is the pre-arrival command's share.

An actuator can switch only at a communication point of a Co-Simulation FMU, so the plant side switches
at the first DAC knot jτ ≥ the arrival (``switch_knot``); ``on_knots(j)`` gives the maps on the L+1
communication points for that switch, built from powers of e^{Aτ} so a period costs one small product.
"""
from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from scipy.linalg import expm

from .dac import Dac
from .lti import PeriodModel

#: arrivals within this fraction of τ after a knot switch at that knot (the arrival time is a sum of floats)
KNOT_TOLERANCE = 1e-9
#: what the actuator plays until θ̂[k] has arrived (``cosim.plant.actuator``; the key ``channel.dropout``)
PRE_ARRIVAL_RULES = ("hold", "last_value", "zero")


def last_value_row(dac: Dac) -> np.ndarray:
    """ℓ (real coordinates): ℓᵀθ = the value the DAC program of θ ends the period with, u(T⁻).

    ZOH holds u((L−1)τ) on the last step; FOH and the ideal DAC end at u(T⁻) = u(0) (periodic basis).
    """
    km = dac.knot_matrix
    return km[-2] if dac.kind == "zoh" else km[-1]


def pre_arrival_map(dac: Dac, rule: str) -> np.ndarray:
    """P with θ_pre = P θ_prev (real coordinates, N × N) for ``rule``."""
    n = dac.basis.n_coeffs
    if rule == "hold":
        return np.eye(n)
    if rule == "zero":
        return np.zeros((n, n))
    if rule == "last_value":
        P = np.zeros((n, n))
        P[0] = math.sqrt(dac.basis.period) * last_value_row(dac)   # u ≡ θ₀/√T
        return P
    raise ValueError(f"pre-arrival rule {rule!r}: must be one of {', '.join(PRE_ARRIVAL_RULES)}")


def switch_knot(arrival_s: float, step: float, steps_per_period: int) -> int:
    """j = the first knot jτ at or after ``arrival_s`` (offset from the period start), in 0..L."""
    if not math.isfinite(arrival_s):
        return steps_per_period
    j = math.ceil(arrival_s / step - KNOT_TOLERANCE)
    return min(max(j, 0), steps_per_period)


class DelayedPeriodModel:
    """G_d, Γ_d for a plant + DAC (module docstring), at any d ∈ [0, T] and on the knot grid."""

    def __init__(self, model: PeriodModel):
        self.model = model
        self.plant, self.dac, self.basis = model.plant, model.dac, model.basis
        self._knot_states: dict[int, np.ndarray] = {}

    # -- any instant d ----------------------------------------------------------------------------
    def G_post(self, times: np.ndarray, d: float, G: np.ndarray | None = None) -> np.ndarray:
        """len(times) × N: the output at ``times`` of each basis function switched on at d
        (``G``: the undelayed G at ``times``, when the caller has it already)."""
        times = np.asarray(times, dtype=float)
        G = self.model.G(times) if G is None else G
        if d <= 0.0:
            return G
        A, c = self.plant.A, self.plant.c
        x_d = self.model.state(d)
        out = np.zeros_like(G)
        for row, t in enumerate(times):
            if t > d:
                out[row] = G[row] - c @ expm(A * (t - d)) @ x_d
        return out

    def G_prev(self, times: np.ndarray, d: float) -> np.ndarray:
        """The pre-arrival command's share G − G_d."""
        return self.model.G(np.asarray(times, dtype=float)) - self.G_post(times, d)

    def Gamma_post(self, d: float) -> np.ndarray:
        """ν × N: x(T) from zero state for each basis function switched on at d."""
        if d <= 0.0:
            return self.model.Gamma_T
        T = self.basis.period
        return self.model.Gamma_T - expm(self.plant.A * (T - d)) @ self.model.state(d)

    # -- the knot grid (the plant side) -----------------------------------------------------------
    def knot_state(self, j: int) -> np.ndarray:
        """x_full(jτ) (ν × N), cached per knot."""
        if j not in self._knot_states:
            self._knot_states[j] = self.model.state(j * self.dac.step)
        return self._knot_states[j]

    @cached_property
    def _powers(self) -> tuple[np.ndarray, np.ndarray]:
        """e^{A mτ} and cᵀ e^{A mτ} for m = 0..L (products of e^{Aτ}: m·ν³ flops, relative error ~mε)."""
        L, n = self.dac.steps_per_period, self.plant.n_states
        Ad = self.plant.segment_exp(self.dac.step)[0]
        P = np.empty((L + 1, n, n))
        P[0] = np.eye(n)
        for m in range(1, L + 1):
            P[m] = P[m - 1] @ Ad
        return P, P.transpose(0, 2, 1) @ self.plant.c

    def post_on_knots(self, j: int, theta: np.ndarray, G_knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y at the L+1 knots, x(T)) of the vector ``theta`` switched on at knot j, from zero state.

        ``G_knots`` is G at the knots (L+1 × N), which the caller has.  y_i = 0 for i ≤ j (j ≥ 1: the
        knot itself is the left limit), G_i θ − cᵀe^{A(i−j)τ} x_full(jτ)θ after it.
        """
        L = self.dac.steps_per_period
        if j <= 0:
            return G_knots @ theta, self.model.Gamma_T @ theta
        P, C = self._powers
        z = self.knot_state(j) @ theta
        y = np.zeros(L + 1)
        y[j + 1:] = G_knots[j + 1:] @ theta - C[1:L - j + 1] @ z
        return y, self.model.Gamma_T @ theta - P[L - j] @ z


def delayed_of(model: PeriodModel) -> DelayedPeriodModel:
    """The delayed maps of ``model``, made on first use and kept with it, so the runs that share one model
    (``PeriodModel.shared``) share its delayed maps and their knot states too."""
    if model.delayed is None:
        model.delayed = DelayedPeriodModel(model)
    return model.delayed
