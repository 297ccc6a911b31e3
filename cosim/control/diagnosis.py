"""Why an ℓ1 loop did not track: the controller's own problem examined at one period, after the run.

For the period's problem  F(θ) = ‖Φθ − α‖² + μ g(θ)  (``cosim.control.fista``, eq. J1 of the paper):

* **μ against the data**: θ = 0 is optimal iff the gradient of f at 0, 2Φᵀα, lies in μ ∂g(0), i.e.
  μ ≥ μ_max = ‖2Φᵀα‖_g* (the dual norm of g: max |·| for the real basis; for the complex basis's pairs
  max(|c₀|, maxₘ ‖(c₂ₘ₋₁, c₂ₘ)‖₂ / √2)).  So a loop whose θ[k] stayed 0 had μ ≥ μ_max, and μ below μ_max / 10 is
  what lets coefficients through; μ_max scales with the plant's gain (Φ = U G).
* **FISTA's convergence**: the objective after the configured iterations against a converged solve
  (``CONVERGED`` iterations, FISTA's error falls like 1/k², Beck & Teboulle 2009 Thm 4.4) as the relative gap
  (F(θ_T) − F*) / F*, and the fewest iterations of ``LADDER`` that bring the gap below ``GAP`` — from θ = 0 with
  the run's step 1/L (a warm start, ``control.start = 'warm'``, needs fewer).

The period's samples are a fresh draw of the controller's sampler and the problem is the undelayed one; the
numbers describe the problem class the run solved, not one draw of it.
"""
from __future__ import annotations

import numpy as np

from .fista import fista, lipschitz, objective

#: iterations of the reference solve, the iteration counts tried, and the relative gap that counts as solved
CONVERGED, LADDER, GAP = 5000, (10, 20, 50, 100, 200, 500, 1000, 2000), 1e-2


def dual_norm(c: np.ndarray, groups: str) -> float:
    """‖c‖ in the dual norm of the regulariser g (module docstring)."""
    if groups == "real":
        return float(np.max(np.abs(c)))
    pairs = np.hypot(c[1::2], c[2::2]) / np.sqrt(2.0)
    return float(max(abs(c[0]), float(np.max(pairs)) if pairs.size else 0.0))


def l1_diagnosis(controller, k: int, x: np.ndarray) -> dict:
    """{mu, mu_max, iterations, gap, iterations_needed} of the ℓ1 problem at period k from state x."""
    s = controller.settings
    idx = controller.draw_samples()
    Phi = controller.G[idx]
    alpha = controller.w_l1 * controller.reference_samples(k)[idx] - controller.H[idx] @ np.asarray(x, dtype=float)
    groups = controller.kind
    mu_max = dual_norm(2.0 * Phi.T @ alpha, groups)
    L = lipschitz(Phi) if s.step == "sampled" else controller.L_bound      # the run's step 1/L
    out = {"period": k, "mu": s.mu, "mu_max": mu_max, "iterations": s.iterations, "gap": None,
           "iterations_needed": None}
    if L <= 0.0:
        return out
    best = objective(Phi, alpha, s.mu, fista(Phi, alpha, s.mu, CONVERGED, L, groups=groups), groups)

    def gap(iterations: int) -> float:
        F = objective(Phi, alpha, s.mu, fista(Phi, alpha, s.mu, iterations, L, groups=groups), groups)
        return (F - best) / max(abs(best), 1e-300)
    out["gap"] = gap(s.iterations)
    out["iterations_needed"] = next((i for i in LADDER if gap(i) <= GAP), None)
    return out
