"""FISTA for the ℓ1-ℓ2 problem of the paper (eq. J1), after Beck & Teboulle (2009), Sec. 4.

    minimise  F(θ) = f(θ) + g(θ),   f(θ) = ‖Φθ − α‖₂²,   g(θ) = μ Σ_groups w_g ‖θ_g‖₂

f is smooth with ∇f(θ) = 2Φᵀ(Φθ − α), Lipschitz constant L(f) = 2 λ_max(ΦᵀΦ) = 2‖Φ‖₂².  With step
1/L (L ≥ L(f)) the iteration, with y₁ = θ₀, t₁ = 1, is

    θ_k     = p_L(y_k) = prox_{g/L}( y_k − ∇f(y_k)/L )
    t_{k+1} = (1 + √(1 + 4 t_k²)) / 2
    y_{k+1} = θ_k + ((t_k − 1)/t_{k+1}) (θ_k − θ_{k−1})

Groups: with the real basis every coefficient is its own group (w = 1, g = μ‖θ‖₁, the prox is the
soft threshold).  With the paper's complex basis the real coordinates of a conjugate pair
(a_m, b_m) = √2 (Re θ_m, −Im θ_m) form a group of weight √2, because
μ(|θ_m| + |θ_{−m}|) = μ √2 ‖(a_m, b_m)‖₂; the prox shrinks the pair's length (the complex soft
threshold), so the complex ℓ1 problem is solved exactly and u stays real.

To make one iteration a single matrix-vector product, the gradient step is precomputed as an affine
map: y − ∇f(y)/L = Q y + q with Q = I − (2/L) ΦᵀΦ and q = (2/L) Φᵀα.
"""
from __future__ import annotations

import numpy as np


def soft_threshold(z: np.ndarray, thr: float, out: np.ndarray | None = None) -> np.ndarray:
    """prox of thr·‖·‖₁: sign(z) max(|z| − thr, 0), written z − clip(z, −thr, thr)."""
    if out is None:
        out = np.empty_like(z)
    np.maximum(z, -thr, out=out)
    np.minimum(out, thr, out=out)
    np.subtract(z, out, out=out)
    return out


def pair_threshold(z: np.ndarray, thr: float, out: np.ndarray | None = None) -> np.ndarray:
    """prox of thr·(|z₀| + √2 Σ_m ‖(z_{2m−1}, z_{2m})‖₂): the complex soft threshold in real coordinates."""
    if out is None:
        out = np.empty_like(z)
    out[0] = z[0] - min(max(z[0], -thr), thr)
    a, b = z[1::2], z[2::2]
    norm = np.hypot(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.maximum(1.0 - (np.sqrt(2.0) * thr) / norm, 0.0)
    scale[norm == 0.0] = 0.0
    np.multiply(a, scale, out=out[1::2])
    np.multiply(b, scale, out=out[2::2])
    return out


PROX = {"real": soft_threshold, "complex": pair_threshold}


def blockwise(prox, blocks: int):
    """``prox`` applied to each of ``blocks`` equal parts of the vector (a plan of H periods: the groups of
    every period are its own, ``cosim.control.ppc``); ``prox`` itself for one block."""
    if blocks == 1:
        return prox

    def apply(z: np.ndarray, thr: float, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            out = np.empty_like(z)
        for zb, ob in zip(z.reshape(blocks, -1), out.reshape(blocks, -1)):
            prox(zb, thr, out=ob)
        return out
    return apply


def lipschitz(Phi: np.ndarray) -> float:
    """L(f) = 2 λ_max(ΦᵀΦ), from the smaller Gram matrix ΦΦᵀ (same nonzero spectrum)."""
    gram = Phi @ Phi.T if Phi.shape[0] <= Phi.shape[1] else Phi.T @ Phi
    return 2.0 * float(np.linalg.eigvalsh(gram)[-1])


def fista(Phi: np.ndarray, alpha: np.ndarray, mu: float, iterations: int, L: float,
          theta0: np.ndarray | None = None, groups: str = "real", blocks: int = 1) -> np.ndarray:
    """``iterations`` FISTA steps on ‖Φθ − α‖² + μ g(θ) from θ₀ (zeros if None), step 1/L.

    ``groups`` selects the regulariser (module docstring): "real" (ℓ1) or "complex" (pairs); ``blocks``: θ is
    that many vectors end to end, each with its own groups (a plan).
    """
    n = Phi.shape[1]
    prox = blockwise(PROX[groups], blocks)
    Q = Phi.T @ Phi
    Q *= -2.0 / L
    Q.flat[:: n + 1] += 1.0
    q = (2.0 / L) * (Phi.T @ alpha)
    thr = mu / L
    theta = np.zeros(n) if theta0 is None else np.array(theta0, dtype=float)
    y = theta.copy()
    z = np.empty(n)
    new = np.empty(n)
    t = 1.0
    for _ in range(iterations):
        np.matmul(Q, y, out=z)
        z += q
        prox(z, thr, out=new)
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        np.subtract(new, theta, out=y)
        y *= (t - 1.0) / t_next
        y += new
        theta, new = new, theta
        t = t_next
    return theta


def objective(Phi: np.ndarray, alpha: np.ndarray, mu: float, theta: np.ndarray, groups: str = "real") -> float:
    """F(θ) = ‖Φθ − α‖² + μ g(θ)."""
    r = Phi @ theta - alpha
    if groups == "real":
        reg = np.abs(theta).sum()
    else:
        reg = abs(theta[0]) + np.sqrt(2.0) * np.hypot(theta[1::2], theta[2::2]).sum()
    return float(r @ r + mu * reg)
