"""How far a stored result may move on another machine: tolerances from the computation's conditioning.

Two IEEE-754 machines running the same code differ in the last bits of BLAS kernels and of numpy's SIMD
loops (``OPENBLAS_CORETYPE``, ``NPY_DISABLE_CPU_FEATURES``); the loop then carries those differences from
period to period.  A stored number is compared with a fresh one within

    tol_q = SAFETY · S_q · ε_period,

where

* ``ε_period`` (``period_rounding``) bounds the relative rounding error ‖δθ[k]‖/‖θ[k]‖ that one period
  makes on any such machine, with ε = 2⁻⁵² and the deterministic inner-product constant γ_n ≈ nε
  (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., §3.1 and Thm 7.2):

  - the L2 law θ = K₂(r − Hx), K₂ = (μ₂I + wGᵀG)⁻¹wGᵀ from one backward-stable solve:
    N·κ₂(μ₂I + wGᵀG)·ε for the solve (its rounding is amplified by the condition number: the law is a
    near-inverse at small μ₂), plus N·ε for the product with (r − Hx);
  - the ℓ1 law, T FISTA iterations from the warm start: each iteration two products of length ≤ N (γ_N
    each), the 1-Lipschitz prox and the momentum step (a factor ≤ 2): 4·T·N·ε;
  - the plant, L communication steps per period, each exact to ε in the state: L·ε, an error of that
    relative size in what the period integrates.

* ``S_q`` (``sensitivity``) is the loop's *measured* amplification, over the whole run, of a relative error
  η in every period's θ[k] and in the warm start it leaves (random signs per entry, drawn anew each
  period): S_q = ‖q(perturbed) − q‖ / (η ‖q‖), taken as the larger of two draws.  η = 1e-6 keeps the
  response linear (FISTA's soft threshold is piecewise linear, the L2 law linear) and is 16 float32 ulps,
  so the codec's rounding acts as a small noise on it rather than as a step.

* ``SAFETY`` = 10 covers the difference between two random draws of ξ and the direction rounding takes.

The codec is the one discontinuity: θ̂ = float32(θ) (or float16) jumps by a whole ulp when θ crosses a
rounding midpoint.  ``codec_is_stable`` checks, period by period, that every θ within the tolerance of the
run's own rounds to the same θ̂; where it holds, no machine within the bound can send a different θ̂ and the
rounding tolerance applies as it is.  Where it does not, the comparison must allow the codec's own error
(2⁻²³ relative per sent value: ``CODEC_STEP``), which ``tolerances`` adds.

Every tolerance is reported with what it was derived from, so a failure says which term it exceeded.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from cosim.control.controller import Controller
from cosim.loop import prepare, run
from cosim.model.basis import complex_to_real, real_coordinates, real_to_complex

EPS = float(np.finfo(float).eps)
SAFETY = 10.0
ETA = 1e-6
#: a float32 value moves by at most one ulp, 2⁻²³ relative, when its rounding flips
CODEC_STEP = 2.0 ** -23


def period_rounding(cfg) -> dict[str, float]:
    """ε_period and its terms (module docstring) for the configuration ``cfg``."""
    setup = prepare(cfg)
    try:
        c = Controller(setup.model, setup.settings, setup.reference, cfg["sim.seed"])
    finally:
        setup.plant.close()
    N = c.G.shape[1]
    terms = {"plant": cfg["sim.steps_per_period"] * EPS}
    if cfg["control.method"] == "l1":
        terms["law"] = 4.0 * cfg["control.iterations"] * N * EPS
    else:
        G = c.G / c.w_l1                                   # the unweighted responses at the grid points
        gram = cfg["control.mu2"] * np.eye(N) + c.w_l2 ** 2 * (G.T @ G)
        terms["kappa"] = float(np.linalg.cond(gram))
        terms["law"] = N * terms["kappa"] * EPS + N * EPS
    terms["period"] = terms["law"] + terms["plant"]
    return terms


def quantities(r) -> dict[str, np.ndarray]:
    """What a golden run stores, as vectors compared normwise."""
    return {"rms": np.array([r.rms]), "error_sq": np.asarray(r.error_sq),
            "theta_50": real_coordinates(r.theta[50], r.config["basis.kind"]), "x_final": np.asarray(r.x_final)}


@contextmanager
def perturbed_law(eta: float, seed: int):
    """Every period's θ[k] and the warm start it leaves multiplied by (1 + η ξ), ξ = ±1 per real coordinate."""
    rng = np.random.default_rng(seed)
    step = Controller.step

    def scaled(v):
        return v * (1.0 + eta * rng.choice((-1.0, 1.0), v.shape))

    def noisy(self, k, x):
        theta = step(self, k, x)
        self.theta_prev = scaled(self.theta_prev)
        if self.kind == "complex":        # in the real coordinates, so that θ stays conjugate-symmetric
            return real_to_complex(scaled(complex_to_real(theta)))
        return scaled(theta)

    Controller.step = noisy
    try:
        yield
    finally:
        Controller.step = step


def sensitivity(cfg, reference=None, eta: float = ETA, seeds=(1, 2)) -> dict[str, float]:
    """S_q for each stored quantity: the measured amplification of a relative error η per period."""
    base = quantities(reference if reference is not None else run(cfg))
    out = {name: 0.0 for name in base}
    for seed in seeds:
        with perturbed_law(eta, seed):
            moved = quantities(run(cfg))
        for name, q in base.items():
            out[name] = max(out[name], float(np.linalg.norm(moved[name] - q) / (eta * np.linalg.norm(q))))
    return out


def codec_is_stable(r, delta_rel: float) -> tuple[bool, int]:
    """Does every θ[k] within ``delta_rel``·‖θ[k]‖ (per sent value) of the run's own round to the same θ̂?

    float32/float16 rounding is monotone, so a value's interval [v − δ, v + δ] holds no rounding midpoint
    iff both ends round alike; zero values are not sent (the support) and stay zero.  Returns the verdict
    and how many sent values lie closer than δ to a midpoint.  True trivially without a codec."""
    cfg = r.config
    if not cfg["channel.enabled"]:
        return True, 0
    dtype = {"float32": np.float32, "float16": np.float16}.get(cfg["channel.value_coding"])
    if dtype is None:
        raise ValueError(f"channel.value_coding = {cfg['channel.value_coding']!r}: the margin check is for "
                         "float32 and float16 (elementwise monotone rounding)")
    close = 0
    for theta in r.theta:
        v = np.atleast_1d(np.asarray(theta))
        parts = np.concatenate([v.real, v.imag]) if np.iscomplexobj(v) else v
        parts = parts[parts != 0.0]
        delta = delta_rel * np.linalg.norm(parts)
        close += int(np.count_nonzero((parts - delta).astype(dtype) != (parts + delta).astype(dtype)))
    return close == 0, close


@dataclass
class Tolerance:
    """tol per stored quantity and the terms it came from (printed when a comparison fails)."""
    tol: dict[str, float]
    terms: dict[str, float]
    sensitivity: dict[str, float]
    codec_stable: bool
    codec_close: int

    def explain(self, name: str) -> str:
        t = self.terms
        law = f"N·κ·ε with κ = {t['kappa']:.4g}" if "kappa" in t else "4·T·N·ε"
        codec = "" if self.codec_stable else (f"; {self.codec_close} sent values within it of a float32 "
                                              f"midpoint, so the codec's step 2^-23 is allowed")
        return (f"{name}: tol {self.tol[name]:.3g} = {SAFETY:g} × S {self.sensitivity[name]:.3g} × "
                f"ε_period {t['period']:.3g} (law {t['law']:.3g}: {law}; plant L·ε {t['plant']:.3g}){codec}")


def tolerances(cfg, reference=None) -> Tolerance:
    """tol_q = SAFETY·S_q·ε_period for each stored quantity of ``cfg``'s run (module docstring)."""
    r = reference if reference is not None else run(cfg)
    terms = period_rounding(cfg)
    S = sensitivity(cfg, r)
    tol = {name: SAFETY * s * terms["period"] for name, s in S.items()}
    stable, close = codec_is_stable(r, max(tol.values()))
    if not stable:
        tol = {name: SAFETY * s * (terms["period"] + CODEC_STEP) for name, s in S.items()}
    return Tolerance(tol, terms, S, stable, close)


def relative_deviation(fresh: np.ndarray, stored) -> float:
    """‖fresh − stored‖ / ‖stored‖ (normwise: a component near zero is judged against the vector's size)."""
    stored = np.asarray(stored, dtype=float)
    return float(np.linalg.norm(np.asarray(fresh, dtype=float) - stored) / np.linalg.norm(stored))
