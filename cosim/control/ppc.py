"""Sparse packetized predictive control: each period one plan Θ[k] = (θ[k|k], …, θ[k+H−1|k]) for the next H
periods, which the plant buffers and plays on when packets are lost (``control.horizon = H``).

After Nagahara, Quevedo & Østergaard, "Sparse Packetized Predictive Control for Networked Control over
Erasure Channels", IEEE TAC 59(7), 2014 (arXiv 1307.8242), and "Packetized Predictive Control for
Rate-Limited Networks via Sparse Representation" (arXiv 1308.0002), on this project's continuous-time,
band-limited input: every period's input is u(t) = Σ_m θ_m ψ_m(t), so a plan is H vectors of N coefficients.

Prediction, in the real cos/sin coordinates of ``cosim.model.lti`` (exact for the LTI plant and its DAC)::

    x_0 = x[k],   x_{j+1} = A_T x_j + Γ_T θ_j,   y_{k+j}(t_n) = H(t_n) x_j + G(t_n) θ_j,   j = 0..H−1

so the sampled outputs of the whole horizon are ``F x[k] + R Θ`` with block j of F = H A_T^j and block (j, i)
of R = H A_T^{j−1−i} Γ_T (i < j), G (i = j), 0 (i > j): the period map applied H times, nothing else.

The problem solved (``PlanController.plan``), with e_j = r_{k+j} − F_j x[k] − R_j Θ on the grid t_1..t_N:

* ℓ1 (``control.method = l1``): for each period j of the horizon K grid points are drawn, in order
  j = 0, 1, …, with the period's own sampler (U_j), and FISTA runs the configured iterations on
  ``Σ_j ρ_j w ‖U_j e_j‖² + μ‖Θ‖₁`` — the paper's eq. J1 for every period of the horizon, with the same data
  weight w (``control.cost_scale``) and the same groups per period (a conjugate pair, or θ₀, as one group of
  weight √2 in the complex basis) — from zero (cold) or from the last plan shifted by one period,
  (θ[k|k−1], …, θ[k+H−2|k−1], 0) (warm);  step 1/L with L = 2‖ΦᵀΦ‖ of the sampled rows (``sampled``) or of all
  rows (``bound``).
* L2 (``control.method = l2``): the dense plan Θ = (μ₂ I + RᵀWR)⁻¹ RᵀW (r − F x[k]) on all N points of every
  period (W = diag(ρ_j w)), the baseline.
* ρ_j = 1 for j < H−1 and ρ_{H−1} = ``control.terminal_weight``: the last period's error counts that much more.

With delay compensation (``control.delay_compensation``, an actuation delay d̂ at knot j > 0,
``cosim.control.controller.DelayCompensation``): only the plan's first entry is delayed — the later ones play
from the plant's buffer at their periods' starts — so period 0 of the horizon takes the delayed maps and the
command that plays before the switch, θ_pre, as a known term: y_0 = H x + G_pre θ_pre + G_d θ_0 and
x_1 = A_T x + (Γ_T − Γ_d) θ_pre + Γ_d θ_0 (``cosim.model.delay``: G_d, Γ_d switched on at d̂, G_pre = G − G_d);
θ_pre is the previous plan's entry for this period (the controller assumes its last plan arrived).  Block
(j, 0) of R becomes H A_T^{j−1} Γ_d and the known term enters the target.  The horizon is the fitted window
(``control.delay_window`` is the one-period law's).

Where this departs from the papers' discrete-time formulation (x[k+1] = A x[k] + B u[k], a plan of H input
values, a cost on the predicted states with a terminal weight P on x[k+H] chosen so the value function is a
Lyapunov function): here a plan entry is a whole period's band-limited input, the cost is each period's
sampled *tracking* error (a reference, not the origin, is followed, so there is no zero state to weight) and
the terminal term is a weight on the last period's error, not a state cost — so the papers' stability
argument from P is not inherited; ``docs/stability.md`` measures instead.  With H = 1 the problem is the
paper's own, and ``Controller`` runs today's code path for it.
"""
from __future__ import annotations

import numpy as np

from .fista import fista, lipschitz


def stacked_maps(G: np.ndarray, H: np.ndarray, A_T: np.ndarray, Gamma_T: np.ndarray, horizon: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(R, F) of the module docstring: (H·N) × (H·N) and (H·N) × ν, for sample rows G (N × n), H (N × ν)."""
    N, n = G.shape
    nu = H.shape[1]
    R = np.zeros((horizon * N, horizon * n))
    F = np.zeros((horizon * N, nu))
    Ap = np.eye(nu)                                   # A_T^j
    powers = [Ap]
    for j in range(horizon):
        F[j * N:(j + 1) * N] = H @ Ap
        R[j * N:(j + 1) * N, j * n:(j + 1) * n] = G
        for i in range(j):                            # θ_i reaches period j through x_j: H A^{j−1−i} Γ
            R[j * N:(j + 1) * N, i * n:(i + 1) * n] = H @ powers[j - 1 - i] @ Gamma_T
        Ap = A_T @ Ap
        powers.append(Ap)
    return R, F


def delayed_maps(G_d: np.ndarray, G_pre: np.ndarray, H: np.ndarray, A_T: np.ndarray, Gamma_T: np.ndarray,
                  Gamma_d: np.ndarray, G: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, F, C) of a horizon whose first entry switches in at d̂ (module docstring): the stacked map of Θ, of x[k],
    and of the known pre-arrival command θ_pre (the outputs are F x + R Θ + C θ_pre)."""
    R, F = stacked_maps(G, H, A_T, Gamma_T, horizon)
    N, n = G.shape
    R[:N, :n] = G_d
    C = np.zeros((horizon * N, n))
    C[:N] = G_pre
    Ap = np.eye(A_T.shape[0])
    for j in range(1, horizon):                       # θ_0 and θ_pre reach period j through x_1
        R[j * N:(j + 1) * N, :n] = H @ Ap @ Gamma_d
        C[j * N:(j + 1) * N] = H @ Ap @ (Gamma_T - Gamma_d)
        Ap = A_T @ Ap
    return R, F, C


def predicted_states(A_T: np.ndarray, Gamma_T: np.ndarray, x: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """x_0..x_H of a plan (real coordinates, H × n): the period map applied entry by entry."""
    out = [np.asarray(x, dtype=float)]
    for theta in plan:
        out.append(A_T @ out[-1] + Gamma_T @ theta)
    return np.array(out)


class PlanController:
    """The plan of the module docstring, in real coordinates; ``plan(k, x, reference_samples)``."""

    def __init__(self, G: np.ndarray, H: np.ndarray, A_T: np.ndarray, Gamma_T: np.ndarray, settings,
                 weight: float, rng: np.random.Generator, kind: str, solve=None):
        h = int(settings.horizon)
        if h < 2:
            raise ValueError(f"control.horizon = {h}: a plan controller needs H ≥ 2 (H = 1 is the paper's loop)")
        if A_T.size == 0 or Gamma_T.size == 0:
            raise ValueError("control.horizon > 1 needs the period map A_T, Γ_T to predict; this model has none")
        self.settings, self.horizon, self.kind, self.rng = settings, h, kind, rng
        self.N, self.n = G.shape
        self.R, self.F = stacked_maps(G, H, A_T, Gamma_T, h)
        rho = np.ones(h)
        rho[-1] = settings.terminal_weight
        self.row_weight = np.repeat(np.sqrt(rho) * weight, self.N)     # √(ρ_j w) per row
        self.Rw = self.R * self.row_weight[:, None]
        self.Fw = self.F * self.row_weight[:, None]
        self.L_bound = lipschitz(self.Rw)
        self.solve = solve if solve is not None else fista    # the C kernel (blocks of groups) or numpy
        self.previous = np.zeros(h * self.n)
        self._G, self._H, self._A, self._Gamma = G, H, A_T, Gamma_T
        self._delayed: dict[int, tuple] = {}           # knot → (Rw, Fw, Cw, L_bound, K2) of a delayed first entry
        if settings.method == "l2":
            self.K2 = self._l2_gain(self.Rw)
        elif settings.method != "l1":
            raise ValueError(f"control.method = {settings.method!r} with control.horizon = {h}: plans are "
                             "computed by l1 (sparse) or l2 (dense); l2-truncated has no plan form")
        self.last_samples: np.ndarray | None = None

    def _l2_gain(self, Rw: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self.settings.mu2 * np.eye(self.horizon * self.n) + Rw.T @ Rw, Rw.T)

    def delayed(self, knot: int, delay) -> tuple:
        """The weighted maps of a first entry switched in at ``knot`` (``delay``: the controller's
        DelayCompensation, for the delayed maps of its model), cached per knot."""
        if knot not in self._delayed:
            d = knot * delay.dac.step
            G_d = delay.delayed.G_post(delay.times, d, self._G)
            R, F, C = delayed_maps(G_d, self._G - G_d, self._H, self._A, self._Gamma,
                                   delay.delayed.Gamma_post(d), self._G, self.horizon)
            w = self.row_weight[:, None]
            Rw = R * w
            self._delayed[knot] = (Rw, F * w, C * w, lipschitz(Rw),
                                   self._l2_gain(Rw) if self.settings.method == "l2" else None)
        return self._delayed[knot]

    def pre_arrival(self) -> np.ndarray:
        """θ_pre of the coming period: the last plan's entry for it (real coordinates)."""
        return self.previous[self.n:2 * self.n].copy()

    def draw(self) -> np.ndarray:
        """The sampled rows of the horizon: K grid points per period, drawn period by period."""
        N, K, s = self.N, self.settings.samples, self.settings
        rows = []
        for j in range(self.horizon):
            idx = np.sort(self.rng.choice(N, K, replace=False) if s.sampler == "choice"
                          else self.rng.permutation(N)[:K])
            rows.append(j * N + idx)
        return np.concatenate(rows)

    def plan(self, x: np.ndarray, r: np.ndarray, knot: int = 0, delay=None) -> np.ndarray:
        """Θ[k] (H × n, real coordinates) from x[k] and the stacked reference samples r (H·N); ``knot`` > 0: its
        first entry switches in there (``delay``: the DelayCompensation whose maps it uses)."""
        s = self.settings
        if knot > 0:
            Rw, Fw, Cw, L_bound, K2 = self.delayed(knot, delay)
            target = self.row_weight * r - Fw @ x - Cw @ self.pre_arrival()
        else:
            Rw, L_bound, K2 = self.Rw, self.L_bound, getattr(self, "K2", None)
            target = self.row_weight * r - self.Fw @ x
        if s.method == "l2":
            theta = K2 @ target
        else:
            rows = self.draw()
            self.last_samples = rows
            Phi = Rw[rows]
            L = lipschitz(Phi) if s.step == "sampled" else L_bound
            start = None
            if s.start == "warm":
                start = np.zeros_like(self.previous)
                start[:-self.n] = self.previous[self.n:]
            if L <= 0.0:
                theta = np.zeros(self.horizon * self.n)
            else:
                theta = self.solve(Phi, target[rows], s.mu, s.iterations, L, start, groups=self.kind,
                                   blocks=self.horizon)
        self.previous = theta
        return theta.reshape(self.horizon, self.n)
