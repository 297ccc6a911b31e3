"""The bound along the draws: the cold-started ℓ1 loop with its thresholds taken out as a disturbance (issue 16).

The thresholds can be taken out exactly instead of bounded by a gain: prox(z) = z − e with |e_i| ≤ μ/L per
coordinate (‖e_g‖₂ ≤ √2 μ/L per conjugate pair), so T FISTA iterations are a linear map of (α, e_1..e_T)
and, cold-started,

    x[k+1] = A_lin(S_k) x[k] + ΓP_T q_r[k] − Γ Σ_j W_j e_j,     A_lin(S) = A_T − ΓP_T(Q_S) (2/L) Φ_Sᵀ H_S,

the linear part keeping the sign of the feedback (``linear_period``).  Along the configuration's own draws
(state-independent: the seeded generator) ``envelope`` bounds every run of that seed and reference,
whatever the thresholds do: ‖x[k]‖ ≤ E_k = ‖x̄[k]‖ + Σ_{j<k} ‖A_lin(S_{k−1}) ⋯ A_lin(S_{j+1})‖ (μ δ_j + φ_j),
φ_j a floating-point allowance.  When the products decay (rate < 1) the loop is input-to-state stable along
those draws with the thresholds as a disturbance of size μ — practical stability, the only kind an
open-loop unstable plant can have (``cosim.studies.stability.l1``'s dead zone).  This is what certifies
loops that need the controller to be stable; it is finite-horizon and per seed, and warm start is outside
it: with the thresholds out, θ[k−1]'s part that neither Γ nor Φ_S sees is kept (eigenvalue 1), so only the
thresholds bound it.

The functions take an ``L1LoopBound`` (the law's weighted rows G, H, the period map A_T, Γ, the draws and
the reference of the configuration); ``L1LoopBound.envelope`` keeps each ``replay``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fista_gain import momentum

#: the envelope's floating-point allowance per period, in units of ε (L + N(T + 1)) (``envelope``); the
#: largest run above the exact-arithmetic bound had 3e-3 of it (‖A_T‖ = 5e12), 64 leaves a factor > 10
ROUNDING = 64.0


@dataclass
class Envelope:
    """The input-to-state bound of the cold-started loop along a draw sequence (``envelope``)."""
    rate: float                    # ‖Φ(n, 0)‖^{1/n}: the linear part's growth per period along the draws
    bound: np.ndarray              # E_k ≥ ‖x[k]‖₂, k = 0..n
    nominal: np.ndarray            # ‖x̄[k]‖₂: the linear part driven by the reference alone
    gain_mu: np.ndarray            # ε̄_k / μ: the thresholds' share, per unit μ

    limit: float = np.inf          # sim.divergence_bound

    @property
    def bounded(self) -> bool:
        """The linear part decays and the envelope stays below the divergence bound: the run provably never
        diverges, and stays within ``bound``."""
        return bool(self.rate < 1.0 and self.bound.max() < self.limit)


@dataclass
class Replay:
    """What ``envelope`` needs from one replay of the draws, for any μ (``replay``)."""
    rate: float
    nominal: np.ndarray            # ‖x̄[k]‖, k = 0..n
    deltas: np.ndarray             # δ_j: the thresholds' bound per unit μ, period j
    trans: np.ndarray              # ‖A_k ⋯ A_{j+1}‖ in a lower-triangular [k, j] table
    scale_x: np.ndarray            # ‖A_T‖ + ‖ΓP_T B‖ per period (the rounding's scale per unit ‖x‖)
    scale_r: np.ndarray            # ‖ΓP_T q_r‖ per period


def spectral_norm(M: np.ndarray) -> float:
    return float(np.linalg.norm(M, 2)) if M.size else 0.0


def linear_period(bound, S: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(A_lin, ΓP_T, δ, L) of one cold-started period on sample set S.

    FISTA with the thresholds taken out is linear: θ_j = z_j − e_j, e_j = z_j − prox(z_j), so
    θ_T = P_T q − Σ_j W_j e_j for q = (2/L)Φᵀα.  ΓP_T and every ΓW_j come from one adjoint pass of
    s_j = (θ_j, θ_{j−1}) = M_{j−1} s_{j−1} + (q − e_j, 0), M = [[(1+β)Q, −βQ], [I, 0]], backwards from
    [Γ, 0].  Each e_j has |e_ji| ≤ μ/L (a real coordinate, the complex θ₀) or ‖e_jg‖₂ ≤ √2 μ/L (a
    conjugate pair), so ‖Γ Σ_j W_j e_j‖ ≤ μ δ with δ = (1/L) Σ_j Σ_g r_g ‖ΓW_j[:, g]‖_F.
    With q = (2/L)Φᵀ(√w r_S) − B x, B = (2/L) Φᵀ H_S:  x[k+1] = A_lin x[k] + ΓP_T q_r − Γ Σ W_j e_j.
    """
    Phi = bound.G[S]
    L = bound.L(S)
    if not L > 0:                                 # Φ_S = 0: θ = 0 this period (Controller.l1)
        return bound.A_T, np.zeros_like(bound.Gamma), 0.0, 0.0
    Q = (Phi.T @ Phi) * (-2.0 / L)
    Q.flat[:: bound.n + 1] += 1.0
    betas = np.concatenate([[0.0], momentum(iterations)[:-1]])     # M_{j−1} uses β_{j−1}; β₀ = 0: y₁ = θ₀
    lam_a, lam_b = bound.Gamma.copy(), np.zeros_like(bound.Gamma)
    gamma_p = np.zeros_like(bound.Gamma)
    delta = 0.0
    for j in range(iterations, 0, -1):           # λ⁽ʲ⁾ is the weight of what enters s_j
        gamma_p += lam_a
        delta += group_norms(lam_a, bound.kind)
        beta = betas[j - 1]
        aq = lam_a @ Q
        lam_a, lam_b = (1.0 + beta) * aq + lam_b, -beta * aq
    B = (2.0 / L) * (Phi.T @ bound.H[S])
    return bound.A_T - gamma_p @ B, gamma_p, delta / L, L


def group_norms(W: np.ndarray, kind: str) -> float:
    """Σ_g r_g ‖W[:, g]‖_F over the prox's groups (r = 1 for a coordinate or θ₀, √2 for a pair)."""
    if kind == "real":
        return float(np.sqrt(np.einsum("ij,ij->j", W, W)).sum())
    pairs = np.sqrt(np.einsum("ij,ij->j", W[:, 1:], W[:, 1:]).reshape(-1, 2).sum(axis=1))
    return float(np.linalg.norm(W[:, 0]) + np.sqrt(2.0) * pairs.sum())


def replay(bound, periods: int, T: int) -> Replay:
    """The linear part along the first ``periods`` draws of the configuration's seed, from its x(0) and
    reference; NaN from an overflow is read as ∞."""
    with np.errstate(over="ignore", invalid="ignore"):      # a diverging linear part: inf, not a bound
        return _replay(bound, periods, T)


def _replay(bound, periods: int, T: int) -> Replay:
    nx = bound.A_T.shape[0]
    a_norm = spectral_norm(bound.A_T)
    x = bound.x0.copy()
    nominal = np.zeros(periods + 1)
    nominal[0] = np.linalg.norm(x)
    stack = np.zeros((periods, nx, nx))          # stack[j] = A_k ⋯ A_{j+1} after period k
    trans = np.zeros((periods, periods))
    deltas, scale_x, scale_r = np.zeros(periods), np.zeros(periods), np.zeros(periods)
    log_rate, prod = 0.0, np.eye(nx)
    for k, S in enumerate(bound.draws(periods)):
        A, gamma_p, deltas[k], L = linear_period(bound, S, T)
        forced = gamma_p @ ((2.0 / L) * (bound.G[S].T @ (bound.w * bound.controller.reference_samples(k)[S]))) \
            if L > 0 else np.zeros(nx)
        x = A @ x + forced
        scale_x[k] = a_norm + spectral_norm(bound.A_T - A)      # ‖A_T‖ + ‖ΓP_T B‖
        scale_r[k] = np.linalg.norm(forced)
        np.matmul(A, stack[:k], out=stack[:k])
        stack[k] = np.eye(nx)
        nominal[k + 1] = np.linalg.norm(x)
        trans[k, : k + 1] = stack_norms(stack[: k + 1])
        prod = A @ prod
        scale = np.linalg.norm(prod, 2) if np.all(np.isfinite(prod)) else np.inf
        if not np.isfinite(scale):                 # an overflowing period map: no bound
            log_rate, prod = np.inf, np.eye(nx)
        elif scale == 0.0:                         # the linear part forgot x entirely
            log_rate, prod = -np.inf, np.eye(nx)
        else:
            log_rate += np.log(scale)
            prod /= scale
    rate = float(np.exp(log_rate / periods))
    return Replay(np.inf if np.isnan(rate) else rate, np.nan_to_num(nominal, nan=np.inf), deltas,
                  np.nan_to_num(trans, nan=np.inf), scale_x, scale_r)


def envelope(bound, r: Replay, T: int, mu: float) -> Envelope:
    """E_k ≥ ‖x[k]‖₂ for the cold-started loop of ``bound``'s configuration (its x(0), reference and draws).

    x̄[k+1] = A_k x̄[k] + ΓP_T q_r[k] from x̄[0] = x(0) is the linear part; the thresholds add at most
    ε̄_k = Σ_{j<k} ‖A_{k−1} ⋯ A_{j+1}‖ (μ δ_j + φ_j), so ‖x[k]‖ ≤ ‖x̄[k]‖ + ε̄_k whatever the thresholds do.
    φ_j is a floating-point allowance: the run computes x[k+1] = A_T x + Γθ as a difference of terms of
    size ‖A_T‖ E_k and ‖Γθ‖, each rounded (relative ~ε per operation, over the L knots of the DAC and
    the N·T products of FISTA), so φ_j = ``ROUNDING`` · ε · (L + N(T + 1)) · (‖A_T‖ E_j + ‖ΓP_T B‖ E_j +
    ‖ΓP_T q_r‖ + μ δ_j).  It is negligible for a well-conditioned plant (≈ 1e-12 relative on the paper's)
    and what keeps the bound above the run when ‖A_T‖ is large (exact arithmetic would not need it).
    """
    periods = len(r.deltas)
    fp = ROUNDING * np.finfo(float).eps * (bound.steps + bound.n * (T + 1))
    E, gain = np.empty(periods + 1), np.zeros(periods + 1)
    E[0] = r.nominal[0]
    share = np.zeros(periods)                    # μ δ_j + φ_j, the disturbance of period j
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(periods):
            share[k] = mu * r.deltas[k] + fp * (r.scale_x[k] * E[k] + r.scale_r[k] + mu * r.deltas[k])
            E[k + 1] = r.nominal[k + 1] + r.trans[k, : k + 1] @ share[: k + 1]
            gain[k + 1] = r.trans[k, : k + 1] @ r.deltas[: k + 1]
        E = np.nan_to_num(E, nan=np.inf)
    return Envelope(r.rate, E, r.nominal, gain, bound.divergence_bound)


def stack_norms(M: np.ndarray) -> np.ndarray:
    """Spectral norms of a stack of square matrices (2 × 2 in closed form: the plants of this project);
    ∞ for a matrix with a non-finite entry."""
    if M.shape[1:] != (2, 2):
        finite = np.all(np.isfinite(M), axis=(1, 2))
        out = np.full(len(M), np.inf)
        if finite.any():
            out[finite] = np.linalg.norm(M[finite], 2, axis=(1, 2))
        return out
    a, b, c, d = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
    f = a * a + b * b + c * c + d * d
    det = a * d - b * c
    out = np.sqrt(0.5 * (f + np.sqrt(np.maximum(f * f - 4.0 * det * det, 0.0))))
    out[~np.all(np.isfinite(M), axis=(1, 2)) | ~np.isfinite(out)] = np.inf
    return out
