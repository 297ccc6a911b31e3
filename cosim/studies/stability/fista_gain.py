"""The ℓ1 controller as a Lipschitz map: a bound on T FISTA iterations, and a sampled check of it (issue 16).

In period k the ℓ1 law (``cosim.control.controller``) runs T FISTA iterations (``cosim.control.fista``) on
Φ = U_S G, α = U_S (r[k] − H x[k]) (weighted by √w), with step 1/L, from θ₀ = 0 (cold) or θ₀ = θ[k−1]
(warm).  Take two runs with the same sample set S, the same L and μ, and inputs (α, θ₀), (α', θ₀').  With
δ for their differences, each iteration is

    δθ_j = prox(Q y_j + q) − prox(Q y'_j + q'),   Q = I − (2/L) ΦᵀΦ,   δq = (2/L) Φᵀ δα,
    δy_{j+1} = (1 + β_j) δθ_j − β_j δθ_{j−1},       β_j = (t_j − 1) / t_{j+1},

and every prox of the law (the soft threshold, the complex pair threshold) is nonexpansive, so

    e_j ≤ ‖Q‖ f_j + ‖δq‖,    f_{j+1} ≤ (1 + β_j) e_j + β_j e_{j−1},    f_1 = e_0 = ‖δθ₀‖,

for bounds e_j ≥ ‖δθ_j‖, f_j ≥ ‖δy_j‖.  The recursion is linear in (‖δq‖, ‖δθ₀‖), so after T iterations

    ‖δθ_T‖ ≤ g_α ‖(2/L) Φᵀ δα‖ + g_θ ‖δθ₀‖          (``fista_gain``)

with g_α, g_θ fixed by T, the momentum sequence t_j and ‖Q‖ (= 1 whenever K < N columns, the paper's
case: ΦᵀΦ is singular).  Thresholds do not enter: the map is positively homogeneous in (α, θ₀, μ), so no
incremental bound can depend on μ.  ``observed_gain`` measures how far below g_α the map really is.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FistaGain:
    """‖δθ_T‖ ≤ alpha ‖(2/L) Φᵀ δα‖ + theta ‖δθ₀‖ for T FISTA iterations (module docstring)."""
    alpha: float
    theta: float


def momentum(iterations: int) -> np.ndarray:
    """β_1 … β_T of FISTA's momentum, β_j = (t_j − 1) / t_{j+1} with t_1 = 1 (``cosim.control.fista``):
    iteration j ends with y_{j+1} = θ_j + β_j (θ_j − θ_{j−1})."""
    betas, t = np.empty(iterations), 1.0
    for j in range(iterations):
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        betas[j] = (t - 1.0) / t_next
        t = t_next
    return betas


def fista_gain(iterations: int, q_norm: float = 1.0) -> FistaGain:
    """The recursion e_j ≤ ‖Q‖ f_j + ‖δq‖, f_{j+1} ≤ (1+β_j) e_j + β_j e_{j−1}, run for each unit source."""
    if iterations < 1:
        raise ValueError(f"iterations = {iterations}: the bound needs at least one iteration")
    betas = momentum(iterations)
    gains = []
    for dq, e0 in ((1.0, 0.0), (0.0, 1.0)):
        e_prev, f = e0, e0
        for beta in betas:
            e = q_norm * f + dq
            f = (1.0 + beta) * e + beta * e_prev
            e_prev = e
        gains.append(float(e_prev))
    return FistaGain(*gains)


def observed_gain(bound, pairs: int = 2000, seed: int = 0) -> float:
    """The largest ‖δθ_T‖ / ‖(2/L)Φᵀδα‖ found on ``pairs`` cold-started pairs of the law of ``bound`` (an
    ``L1LoopBound``: random sample sets and α, half the δα along Φ_S's weakest direction): how far below
    g_α the map is."""
    from ...control.fista import fista
    s = bound.settings
    rng = np.random.default_rng(seed)
    N, K = bound.G.shape[0], s.samples
    worst = 0.0
    for i in range(pairs):
        S = np.sort(rng.permutation(N)[:K])
        Phi = bound.G[S]
        L = bound.L(S)
        alpha = rng.normal(size=K) * rng.uniform(0.01, 3.0)
        if i % 2:
            U, sv, _ = np.linalg.svd(Phi, full_matrices=False)
            d = U[:, np.sum(sv > 1e-10 * sv[0]) - 1] * rng.uniform(1e-3, 1.0)
        else:
            d = rng.normal(size=K) * rng.uniform(1e-3, 1.0)
        dq = np.linalg.norm((2.0 / L) * Phi.T @ d)
        if dq > 0:
            t1 = fista(Phi, alpha, s.mu, s.iterations, L, groups=bound.kind)
            t2 = fista(Phi, alpha + d, s.mu, s.iterations, L, groups=bound.kind)
            worst = max(worst, float(np.linalg.norm(t2 - t1)) / dq)
    return worst
