"""Stability of the L2 (packetized predictive) loop under packet dropouts: every pattern of at most D consecutive
losses (``cosim stability --horizon H --max-dropouts D``).

The L2 plan law is linear: Θ[k] = K (r − F x[k]) (``cosim.control.ppc``; with H = 1 the paper's θ₂[k] =
K₂(r[k] − H x[k])), so for the error dynamics (r = 0) each entry of the plan is θ_j = E_j x[k], j = 0..H−1.
With the plant's plan buffer (``cosim.plant.actuator``) and an ideal-timing channel, when the packet of period
k arrives and the next m − 1 are lost (1 ≤ m ≤ D + 1), the plant plays θ_0, …, θ_{m−1} — the plan's entries
while they last, then the dropout rule θ_j = P θ_{j−1} (hold P = I, last_value, zero) — so the state at the
next arrival is

    x[k+m] = M_m x[k],    M_m = A_T^m + Σ_{j<m} A_T^{m−1−j} Γ_T E_j,   E_j = P^{j−H+1} E_{H−1} for j ≥ H.

The loop converges for every such pattern iff the joint spectral radius ρ̂ of {M_1, …, M_{D+1}} is < 1
(arrivals are at most D + 1 periods apart, so the states between arrivals stay bounded).  ``bounds``:

* lower bound: max over every product Π of length ℓ ≤ ``max_length`` of ρ(Π)^{1/ℓ} — a periodic loss pattern
  with ρ(Π) ≥ 1 is one under which the loop does not converge (proven unstable);
* upper bound: min over ℓ ≤ ``max_length`` and over the norms below of max over products of length ℓ of
  ‖Π‖^{1/ℓ} (every induced norm and every ℓ gives a valid bound) — < 1 proves every pattern stable.  The
  norms: the spectral norm ‖Π‖₂, and ‖Π‖_X = ‖R Π R⁻¹‖₂ for X = RᵀR the solution of X = I + Σ_i M_iᵀ X M_i when
  that converges (a common quadratic Lyapunov function of the set: then ‖M_i‖_X < 1 for each) and of
  X = I + M_1ᵀ X M_1 (the loop without losses).  With one map (D = 0) both bounds are its ρ, exactly.

Between the two the verdict is "not proven".  ``replay`` runs the closed loop itself (``cosim.loop``: the
exact plant, the actuator's plan buffer, a scripted-loss channel) under the worst product's pattern, repeated,
from x0 with r = 0, and measures the state's growth per cycle: it must be ρ(Π).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...config import Config


def _law(cfg: Config):
    """(E: the plan entries' maps x ↦ θ_j, H·n × ν stacked; A_T; Γ_T; P) of the configuration's L2 law, from the
    controller the loop itself runs (real coordinates)."""
    from ...assemble import build_plant_model, control_settings, reference_function
    from ...control.controller import Controller
    from ...model.delay import pre_arrival_map
    from ...model.lti import PeriodModel
    if cfg["control.method"] != "l2":
        raise ValueError(f"control.method = {cfg['control.method']!r}: the dropout bounds are for the linear L2 "
                         "law (control.method = l2); the ℓ1 law is measured by `cosim ppc`")
    if cfg["control.delay_compensation"] != "none":
        raise ValueError(f"control.delay_compensation = {cfg['control.delay_compensation']!r}: the dropout bounds "
                         "assume ideal timing (a plan acts from its period's start); set it to 'none'")
    plant, basis, dac = build_plant_model(cfg)
    ctrl = Controller(PeriodModel(plant, dac), control_settings(cfg), reference_function(cfg), cfg["sim.seed"])
    real = PeriodModel.shared(plant, replace(dac, basis=replace(basis, kind="real")))
    if ctrl.ppc is not None:
        E = -ctrl.ppc.K2 @ ctrl.ppc.Fw                 # Θ = K (w r − w F x): r = 0
    else:
        E = -ctrl.K2 @ ctrl.H_l2
    return E, np.asarray(real.A_T), np.asarray(real.Gamma_T), pre_arrival_map(dac, cfg["channel.dropout"])


def interval_maps(cfg: Config, max_dropouts: int) -> list[np.ndarray]:
    """M_1, …, M_{D+1} of the module docstring (M_m: from one arrival to the next, m − 1 losses between)."""
    if not (isinstance(max_dropouts, int) and max_dropouts >= 0):
        raise ValueError(f"--max-dropouts {max_dropouts!r}: must be an integer >= 0")
    E, A, Gamma, P = _law(cfg)
    H, n = cfg["control.horizon"], A.shape[0]
    N = Gamma.shape[1]
    entries = [E[j * N:(j + 1) * N] for j in range(H)]
    out = []
    for m in range(1, max_dropouts + 2):
        M, theta = np.linalg.matrix_power(A, m), None
        for j in range(m):
            theta = entries[j] if j < H else P @ theta
            M = M + np.linalg.matrix_power(A, m - 1 - j) @ Gamma @ theta
        out.append(M)
    assert all(M.shape == (n, n) for M in out)
    return out


@dataclass
class Bounds:
    lower: float                  # max ρ(Π)^{1/ℓ}
    lower_product: tuple[int, ...]   # interval lengths m of that product (one cycle of the worst pattern)
    upper: float                  # min_ℓ max ‖Π‖₂^{1/ℓ}
    upper_length: int
    max_length: int
    products: int                 # products evaluated

    @property
    def verdict(self) -> str:
        if self.upper < 1.0:
            return "proven stable"
        if self.lower >= 1.0:
            return "proven unstable"
        return "not proven"

    def pattern(self) -> str:
        """The worst cycle as arrivals (✓) and losses (✗), period by period."""
        return "".join("✓" + "✗" * (m - 1) for m in self.lower_product)


def _lyapunov_factor(maps: list[np.ndarray], iterations: int = 2000) -> np.ndarray | None:
    """R with RᵀR = X = I + Σ M_iᵀ X M_i (fixed point), or None when the iteration does not converge."""
    n = maps[0].shape[0]
    X = np.eye(n)
    for _ in range(iterations):
        nxt = np.eye(n) + sum(M.T @ X @ M for M in maps)
        if not np.all(np.isfinite(nxt)) or np.linalg.norm(nxt) > 1e12:
            return None
        if np.linalg.norm(nxt - X) <= 1e-13 * np.linalg.norm(nxt):
            return np.linalg.cholesky(nxt).T
        X = nxt
    return None


def bounds(maps: list[np.ndarray], max_length: int | None = None, budget: int = 200_000) -> Bounds:
    """The lower and upper bounds on the joint spectral radius of ``maps`` (module docstring), over every product
    of length ≤ ``max_length`` (default: the longest whose products fit ``budget``)."""
    q = len(maps)
    if q == 1:                                        # one map: its joint spectral radius is its ρ
        rho = float(np.max(np.abs(np.linalg.eigvals(maps[0]))))
        return Bounds(rho, (1,), rho, 1, 1, 1)
    if max_length is None:
        max_length = max(1, int(math.log(budget) / math.log(q)))
    norms = [np.eye(maps[0].shape[0])] + [R for R in (_lyapunov_factor(maps), _lyapunov_factor(maps[:1]))
                                          if R is not None]
    inverses = [np.linalg.inv(R) for R in norms]
    lower, lower_word, upper, upper_len, count = 0.0, (), math.inf, 1, 0
    level = [((), np.eye(maps[0].shape[0]))]
    for length in range(1, max_length + 1):
        nxt, worst = [], [0.0] * len(norms)
        for word, prod in level:
            for i, M in enumerate(maps):
                P = M @ prod
                count += 1
                rho = float(np.max(np.abs(np.linalg.eigvals(P)))) ** (1.0 / length)
                if rho > lower * (1 + 1e-12):         # the shortest cycle of the worst growth
                    lower, lower_word = rho, word + (i,)
                for j, (R, Ri) in enumerate(zip(norms, inverses)):
                    worst[j] = max(worst[j], float(np.linalg.norm(R @ P @ Ri, 2)) ** (1.0 / length))
                nxt.append((word + (i,), P))
        if min(worst) < upper:
            upper, upper_len = min(worst), length
        level = nxt
    # products are applied right to left: the first interval of the cycle is the word's first letter
    return Bounds(lower, tuple(i + 1 for i in lower_word), upper, upper_len, max_length, count)


def run_pattern(cfg: Config, arrivals: set[int], periods: int, x0=None) -> list[np.ndarray]:
    """x[0..periods] of the closed loop (``cosim.loop`` on the exact plant, r = 0, from ``x0``) when only the
    packets of the periods in ``arrivals`` arrive (``ScriptedLossChannel``)."""
    from ...loop import LoopProcess, drive_alone, finish, prepare
    from ...network.ideal import ScriptedLossChannel
    from ...results import Result
    over = {"plant.model": "exact", "reference.sin": [], "reference.cos": [], "reference.offset": 0.0,
            "sim.periods": periods, "channel.enabled": False, "sim.open_loop": False, "sim.divergence_bound": 1e300}
    if x0 is not None:
        over["plant.x0"] = list(x0)
    run_cfg = cfg.replace(**over)
    setup = prepare(run_cfg)
    result = Result(config=run_cfg, keep="scalars")
    proc = LoopProcess(run_cfg, setup, ScriptedLossChannel(run_cfg["sim.period"], lambda j: j not in arrivals), result)
    try:
        drive_alone(proc.periods())
    finally:
        setup.plant.close()
    finish(proc, 0.0)
    return result.x + ([result.x_final] if result.x_final is not None else [])


def replay(cfg: Config, cycle: tuple[int, ...], cycles: int = 30, x0: tuple[float, ...] | None = None
           ) -> dict[str, Any]:
    """The closed loop under ``cycle`` (interval lengths m) repeated ``cycles`` times, r = 0, from ``x0``; the
    state's growth per cycle (fitted over the second half) against ρ of the cycle's product."""
    arrivals, k = [], 0
    for _ in range(cycles):
        for m in cycle:
            arrivals.append(k)
            k += m
    periods = k
    xs = run_pattern(cfg, set(arrivals), periods, x0)
    starts = [np.linalg.norm(xs[a]) for a in arrivals[::len(cycle)] if a < len(xs)]
    logs = np.log(np.maximum(starts, 1e-300))
    half = len(logs) // 2
    slope = float(np.polyfit(np.arange(half, len(logs)), logs[half:], 1)[0]) if len(logs) - half >= 2 else math.nan
    return {"periods": periods, "growth_per_cycle": math.exp(slope), "norms": starts}
