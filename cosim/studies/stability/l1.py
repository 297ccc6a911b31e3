"""A certified sufficient condition for the stability of the ℓ1 loop (the paper's future work, issue 16).

**The controller as a Lipschitz map** (``cosim.studies.stability.fista_gain``): for a fixed iteration count T,
FISTA from a given start is Lipschitz, ‖δθ_T‖ ≤ g_α ‖(2/L) Φᵀ δα‖ + g_θ ‖δθ₀‖, with g_α, g_θ fixed by T,
the momentum sequence and ‖Q‖; thresholds do not enter (the map is positively homogeneous in (α, θ₀, μ),
so no incremental bound can depend on μ).

**The loop.**  With the exact period map x[k+1] = A_T x[k] + Γ θ[k] (real coordinates, θ̂ = θ) and
δα = −√w U_S H δx, put c_S = (2/L) w ‖G_Sᵀ H_S P^{-1/2}‖ for a fixed weighted norm ‖x‖_P = ‖P^{1/2} x‖,
a = ‖P^{1/2} A_T P^{-1/2}‖ and γ = ‖P^{1/2} Γ‖.  The differences of two trajectories under the same
reference and the same draws then obey the comparison system (componentwise, nonnegative)

    ( ‖δx[k+1]‖_P )    ( a + γ g_α c_S   γ g_θ ) ( ‖δx[k]‖_P  )
    (  ‖δθ[k]‖    ) ≤  (    g_α c_S        g_θ ) ( ‖δθ[k−1]‖  ) = M_S (…),        g_θ = 0 when cold.

If ρ(M) < 1 for M ≥ M_S entrywise over every sample set, the loop is incrementally exponentially stable
(any two trajectories approach each other at rate ρ(M) per period), hence input-to-state stable with
respect to the reference: ‖x[k]‖ stays bounded for every bounded r.  ``certify`` reports the margin
1 − ρ(M) for the worst sample set (rigorous bounds over all C(N, K) sets, ``worst_case_c``) and, as a
finite-horizon check, the growth rate of the product of M_S along the configuration's own draws.

**The bound along the draws (cold start)** (``cosim.studies.stability.l1_envelope``): the thresholds taken out
exactly as a disturbance of size μ/L, the remaining linear loop keeps the sign of the feedback, and
``envelope`` bounds ‖x[k]‖ of the run of the configuration's seed, whatever the thresholds do — practical
stability, the only kind an open-loop unstable plant can have (below); per seed and finite-horizon, cold
start only.

**The necessary side.**  Cold (or warm from θ[k−1] = 0), FISTA returns exactly 0 while ‖2Φᵀα‖_∞ ≤ μ:
for r = 0 that holds, whatever S, for every ‖x‖₂ < R = μ / (2 max_j Σ_{K largest i} |G̃_ij| ‖h̃_i‖) (G̃, H̃
the law's weighted rows, so ‖G̃_Sᵀ H̃_S x‖_∞ ≤ R⁻¹ μ/2 ‖x‖; ``dead_zone_radius``).  Near
x = 0 the loop is then the open loop, so if ρ(A_T) ≥ 1 the equilibrium is not asymptotically stable
whatever the other settings — the ℓ1 loop can at best be practically stable around an open-loop
unstable plant, at amplitudes beyond ~R.  With the reference, |r(t)| ≤ r_max, the same holds on a smaller
ball R_ref; while the open loop from x(0) stays inside it the run *is* that open loop, so when it crosses
``sim.divergence_bound`` first, the run diverges in that period: the verdict ``unstable``
(``open_loop_crossing``).

Verdicts (``certify``), strongest first: ``certified`` (ρ(M) < 1 over every sample set, and the bound on
‖x[k]‖ it gives for this x(0) and |r| ≤ r_max below ``sim.divergence_bound``; ``certified beyond the
divergence bound`` when that bound is not), ``unstable`` (from x(0) the run stays in the dead zone until it
crosses ``sim.divergence_bound``: a prediction of that run),
``bounded on its draws`` (the envelope's rate < 1 and E_k below ``sim.divergence_bound``: that seed's run
provably never diverges), ``not certified``.

Assumptions (printed by ``cosim stability --method l1``): the plant is the LTI model (A, b, c, d) of the
configuration, stepped exactly; θ̂[k] = θ[k] (no loss, delay, quantisation or budget on the link); the
sample draws do not depend on the state (they come from the seeded generator).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ...config import Config, ConfigError
from ...model.basis import sample_times
from .fista_gain import FistaGain, fista_gain
from .l1_envelope import Envelope, envelope, replay
from .l1_envelope import spectral_norm as _spectral_norm


class CertificateError(ConfigError):
    """The configuration is outside what the certificate handles; the message says what and what to do."""


def spectral_radius(M: np.ndarray) -> float:
    """ρ(M); ∞ for a matrix with a non-finite entry (an unbounded constant)."""
    if not np.all(np.isfinite(M)):
        return np.inf
    return float(np.max(np.abs(np.linalg.eigvals(M))))


#: ρ(A_T) above 1 + this is open-loop unstable (below: rounding of a marginal plant)
UNSTABLE_TOL = 1e-9


@dataclass
class Certificate:
    """What ``certify`` found; ``verdict`` is ``certified``, ``bounded on its draws``, ``unstable`` or
    ``not certified`` (module docstring)."""
    verdict: str
    margin: float                  # 1 − ρ(M) for the worst sample set (negative: not certified)
    rho_worst: float
    rho_draws: float | None        # growth rate per period of ∏ M_S along the configuration's draws
    gain: FistaGain
    a: float
    gamma: float
    c_worst: float
    c_draws_max: float | None
    rho_open_loop: float           # ρ(A_T)
    dead_zone_radius: float
    norm: str                      # which ‖x‖_P was used
    envelope: "Envelope | None"    # the input-to-state bound along the draws (cold start), or None
    reasons: list[str] = field(default_factory=list)
    assumptions: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k not in ("gain", "envelope")}
        d["gain_alpha"], d["gain_theta"] = self.gain.alpha, self.gain.theta
        if self.envelope is not None:
            e = self.envelope
            d["envelope"] = {"rate": e.rate, "bound_max": float(e.bound.max()),
                             "nominal_max": float(e.nominal.max()), "threshold_gain_max": float(e.gain_mu.max())}
        return d


ASSUMPTIONS = [
    "the plant is the configuration's LTI model (plant.A, plant.b, plant.c, plant.d) with its exact period map "
    "x[k+1] = A_T x[k] + Γ θ[k]",
    "the actuator plays θ[k] itself: no loss, delay, quantisation or budget on the link",
    "the K sample indices are drawn independently of the state (the seeded generator), as in the runs",
    "certified = incrementally exponentially stable: two trajectories under the same reference and draws "
    "approach each other at rate ρ(M), so x stays bounded for every bounded reference",
]


class L1LoopBound:
    """The controller's rows and the period map of a configuration, and the certificate's constants."""

    def __init__(self, cfg: Config):
        from ...assemble import build_plant_model, control_settings
        from ...control.controller import Controller
        from ...model.lti import PeriodModel
        s = control_settings(cfg)
        self.method = s.method
        if s.method != "l1":
            s = replace(s, method="l1")
        if s.delay_compensation != "none":
            raise CertificateError(f"control.delay_compensation = {s.delay_compensation!r}: the certificate covers "
                                   "the paper's problem (θ[k] acts from kT on); set it to 'none'")
        if cfg["plant.fmu"] and cfg["plant.model_source"] != "config":
            raise CertificateError(f"plant.fmu = {cfg['plant.fmu']!r}: the certificate needs the plant as (A, b, c, d); "
                                   "give them in plant.A … plant.d and set plant.model_source = 'config'")
        plant, basis, dac = build_plant_model(cfg)
        with np.errstate(all="ignore"):
            model = PeriodModel(plant, replace(dac, basis=replace(basis, kind="real")))
            A_T, Gamma = np.array(model.A_T), np.array(model.Gamma_T)
            times = sample_times(basis.period, basis.n_coeffs, s.grid)
            maps = (("A_T = e^{A T}", A_T), ("Γ_T (the state at T for each basis function)", Gamma),
                    ("G (the forced response on the sample grid)", model.G(times)),
                    ("H (the free response on the sample grid)", model.H(times)))
            for name, M in maps:
                # 1e150: the law squares these (ΦᵀΦ, L = 2‖Φ‖²); beyond it a finite map still overflows
                if not (np.all(np.isfinite(M)) and np.abs(M).max(initial=0.0) < 1e150):
                    raise CertificateError(
                        f"the exact period map is not finite: {name} has non-finite (or overflowing, ≥ 1e150) "
                        f"entries (plant.A = {cfg['plant.A']}, sim.period = {basis.period:g} s; ‖A‖·T = "
                        f"{np.linalg.norm(plant.A, 2) * basis.period:.3g}). The certificate needs finite A_T, Γ, G "
                        "and H: check plant.A and sim.period")
        self.settings = s
        from ...assemble import reference_function
        self.controller = Controller(model, s, reference_function(cfg), cfg["sim.seed"])
        ctl = self.controller
        self.w = ctl.w_l1
        self.x0 = np.array(cfg["plant.x0"], dtype=float)
        self.r_max = abs(cfg["reference.offset"]) + sum(abs(a) for a, _ in cfg["reference.sin"] + cfg["reference.cos"])
        self.G, self.H = np.array(ctl.G), np.array(ctl.H)      # the law's rows, weighted by √w
        if not ctl.L_bound > 1e-300:
            raise CertificateError(
                "the input does not reach the output on the sample grid (G = 0 to rounding: plant.b = "
                f"{cfg['plant.b']}, plant.c = {cfg['plant.c']}): the ℓ1 law sends θ = 0 every period, there is no "
                "loop to certify; check plant.b and plant.c")
        self.A_T, self.Gamma = A_T, Gamma
        self.L_bound = ctl.L_bound
        self.kind = basis.kind
        self.periods = cfg["sim.periods"]
        self.divergence_bound = cfg["sim.divergence_bound"]
        self.n = self.G.shape[1]
        self.seed = cfg["sim.seed"]
        self.steps = cfg["sim.steps_per_period"]
        self.outside = outside_assumptions(cfg)
        self._drawn: list[np.ndarray] = []
        self._cache: dict[tuple, object] = {}      # draw constants per norm, replays per iteration count

    # -- per sample set ---------------------------------------------------------------------------
    def L(self, S: np.ndarray) -> float:
        from ...control.fista import lipschitz
        return lipschitz(self.G[S]) if self.settings.step == "sampled" else self.L_bound

    def q_norm(self, S: np.ndarray) -> float:
        """‖I − (2/L) Φ_SᵀΦ_S‖: 1 whenever K < N (ΦᵀΦ is singular, and 2λmax ≤ L keeps the rest in [0, 1])."""
        if len(S) < self.n:
            return 1.0
        Phi = self.G[S]
        lam = np.linalg.eigvalsh(Phi.T @ Phi)
        L = self.L(S)
        return float(max(abs(1.0 - 2.0 * lam[-1] / L), abs(1.0 - 2.0 * lam[0] / L)))

    def c(self, S: np.ndarray, P_half_inv: np.ndarray) -> float:
        """c_S = (2/L) ‖Φ_Sᵀ U_S H P^{-1/2}‖: ‖(2/L) Φᵀ δα‖ per unit ‖δx‖_P (0 when Φ_S = 0: the law then
        returns θ = 0, as ``Controller.l1`` does for L = 0)."""
        L = self.L(S)
        return 2.0 / L * _spectral_norm(self.G[S].T @ (self.H[S] @ P_half_inv)) if L > 0 else 0.0

    def worst_case_c(self, P_half_inv: np.ndarray) -> float:
        """An upper bound of c_S over every K-subset S of the N grid rows: c_S ≤ (2/L)‖G_S‖ · ‖H̃_S‖, each
        factor bounded over S on its own (``worst_case_step``), with ‖H̃_S‖² ≤ min(‖H̃‖², Σ of the K largest
        ‖h̃_i‖²) (a row subset, and ‖·‖ ≤ ‖·‖_F)."""
        K = self.settings.samples
        Ht = self.H @ P_half_inv
        h2 = np.sort(np.einsum("ij,ij->i", Ht, Ht))[::-1]
        step = self.worst_case_step()
        return float(step * np.sqrt(min(_spectral_norm(Ht) ** 2, h2[:K].sum()))) if np.isfinite(step) else np.inf

    def worst_case_step(self) -> float:
        """An upper bound of (2/L)‖G_S‖ over every K-subset S.  With the sampled step L = 2‖G_S‖², so it is
        1/‖G_S‖, and ‖G_S‖ ≥ max(K-th smallest ‖g_i‖, (Σ of the K smallest ‖g_i‖² / min(K, n))^½) because
        ‖G_S‖² ≥ ‖G_S‖_F² / rank; with the bound step L = 2‖G‖² and ‖G_S‖² ≤ min(‖G‖², Σ of the K largest
        ‖g_i‖²)."""
        K = self.settings.samples
        g2 = np.sort(np.einsum("ij,ij->i", self.G, self.G))
        if self.settings.step == "sampled":
            G_min = max(np.sqrt(g2[K - 1]), np.sqrt(g2[:K].sum() / min(K, self.n)))
            return float(1.0 / G_min) if G_min > 0 else np.inf
        return float(2.0 / self.L_bound * min(_spectral_norm(self.G), np.sqrt(g2[::-1][:K].sum())))

    def dead_zone_radius(self, mu: float | None = None, r_max: float = 0.0) -> float:
        """R: FISTA returns 0 (cold) for every S and every ‖x‖₂ < R while |r(t)| ≤ r_max (module docstring).

        ‖2Φᵀα‖_∞ ≤ μ is implied by 2 (r_max √w max_j Σ_{i∈S} |G_ij| + max_j Σ_{i∈S} |G_ij| ‖h_i‖ ‖x‖) ≤ μ,
        each sum bounded over S by the K largest terms of its column j (G, H the law's weighted rows).
        """
        K = self.settings.samples
        mu = self.settings.mu if mu is None else mu
        top = lambda terms: float(np.sort(terms, axis=0)[::-1][:K].sum(axis=0).max())   # noqa: E731
        worst = top(np.abs(self.G) * np.linalg.norm(self.H, axis=1)[:, None])     # N × n: |G_ij| ‖h_i‖
        free = mu - 2.0 * r_max * self.w * top(np.abs(self.G))
        if free <= 0.0:
            return 0.0
        # 1 − 1e-9: the sums are rounded, and FISTA's zero test is exact
        return free / (2.0 * worst) * (1.0 - 1e-9) if worst > 0 else np.inf

    def draws(self, periods: int) -> list[np.ndarray]:
        """The sample sets the configuration's run draws in its first ``periods`` periods (the same generator
        from the same seed), replayed once and kept."""
        if len(self._drawn) < periods:
            self.controller.rng = np.random.default_rng(self.seed)
            self._drawn = [self.controller.draw_samples() for _ in range(periods)]
        return self._drawn[:periods]

    def envelope(self, periods: int, iterations: int | None = None, mu: float | None = None) -> Envelope:
        """E_k ≥ ‖x[k]‖₂ along the first ``periods`` draws, cold start (``l1_envelope``); each iteration
        count's replay is kept, so every μ after the first costs one pass over its tables."""
        T = iterations or self.settings.iterations
        key = ("replay", periods, T)
        if key not in self._cache:
            self._cache[key] = replay(self, periods, T)
        return envelope(self, self._cache[key], T, self.settings.mu if mu is None else mu)

    # -- the certificate --------------------------------------------------------------------------
    def norms(self) -> dict[str, np.ndarray]:
        """Candidate P^{1/2} for ‖x‖_P: the identity, and (A_T stable) the discrete Lyapunov P of A_T."""
        from scipy.linalg import solve_discrete_lyapunov
        nx = self.A_T.shape[0]
        out = {"euclidean": np.eye(nx)}
        if spectral_radius(self.A_T) < 1.0 - UNSTABLE_TOL:
            try:
                P = solve_discrete_lyapunov(self.A_T.T, np.eye(nx))      # A_Tᵀ P A_T − P = −I
            except np.linalg.LinAlgError:                             # nearly marginal: the identity serves
                return out
            w, V = np.linalg.eigh(0.5 * (P + P.T))
            if np.all(np.isfinite(w)) and w[0] > 0:
                out["lyapunov"] = (V * np.sqrt(w)) @ V.T
        return out

    def draw_constants(self, periods: int, P_half_inv: np.ndarray) -> list[tuple[float, float]]:
        """(‖Q_S‖, c_S) for each of the first ``periods`` draws of the configuration's seed (kept: the draws
        do not depend on the iterations or the start, so one replay serves them all)."""
        key = ("constants", periods, P_half_inv.tobytes())
        if key not in self._cache:
            self._cache[key] = [(self.q_norm(S), self.c(S, P_half_inv)) for S in self.draws(periods)]
        return self._cache[key]

    def certified_bound(self, M: np.ndarray, g_alpha: float, gamma: float, Ph: np.ndarray, Pi: np.ndarray,
                        periods: int) -> float:
        """X ≥ ‖x[k]‖₂ for k ≤ ``periods`` when ρ(M) < 1: the comparison system from v₀ = (‖x(0)‖_P, 0) driven
        by b = (γ g_α β, g_α β), β ≥ ‖(2/L) Φ_Sᵀ √w r_S‖ over every S and |r| ≤ r_max (FISTA maps (q, θ₀) = 0
        to 0, so ‖θ[k]‖ ≤ g_α(c_S ‖x‖_P + β) + g_θ ‖θ[k−1]‖):  v_k ≤ M^k v₀ + (I − M)⁻¹ b."""
        beta = self.worst_case_step() * self.w * self.r_max * np.sqrt(self.settings.samples)
        b = np.array([gamma * g_alpha * beta, g_alpha * beta])
        with np.errstate(over="ignore", invalid="ignore"):
            steady = np.linalg.solve(np.eye(2) - M, b)[0] if np.all(np.isfinite(b)) else np.inf
            v, top = np.array([np.linalg.norm(Ph @ self.x0), 0.0]), 0.0
            for _ in range(periods + 1):
                top = max(top, v[0])
                v = M @ v
        return float(_spectral_norm(Pi) * (top + steady))

    def open_loop_crossing(self, R_ref: float, periods: int) -> int | None:
        """The period k in which the open loop from x(0) crosses ``sim.divergence_bound`` while it stays in the
        dead zone ‖x‖ < R_ref (θ = 0 there, so the run is that open loop), or None."""
        x = self.x0.copy()
        for k in range(periods):
            if not np.linalg.norm(x) < R_ref:
                return None
            x = self.A_T @ x
            if not np.linalg.norm(x) <= self.divergence_bound:
                return k
        return None

    def certify(self, draws: int | None = None, iterations: int | None = None, start: str | None = None,
                mu: float | None = None) -> Certificate:
        """The worst-case margin over the candidate norms, the draws' rate, the dead zone and the verdict;
        ``iterations``, ``start`` and ``mu`` replace the configuration's (the rest of the law is the same)."""
        s = replace(self.settings, iterations=iterations or self.settings.iterations,
                    start=start or self.settings.start, mu=self.settings.mu if mu is None else mu)
        if s.iterations < 1:
            raise CertificateError(f"control.iterations = {s.iterations}: the certificate needs at least one iteration")
        gain = fista_gain(s.iterations, 1.0)
        gamma_theta = gain.theta if s.start == "warm" else 0.0
        best = None
        for name, Ph in self.norms().items():
            Pi = np.linalg.inv(Ph)
            a = _spectral_norm(Ph @ self.A_T @ Pi)
            gamma = _spectral_norm(Ph @ self.Gamma)
            c = self.worst_case_c(Pi)
            M = comparison_matrix(a, gamma, gain.alpha * c, gamma_theta)
            rho = spectral_radius(M)
            if best is None or rho < best[0]:
                best = (rho, name, Ph, Pi, a, gamma, c, M)
        rho, name, Ph, Pi, a, gamma, c, M = best
        rho_draws = c_max = None
        if draws:
            constants = self.draw_constants(draws, Pi)
            gains = {q: fista_gain(s.iterations, q) for q in {q for q, _ in constants}}
            Ms = [comparison_matrix(a, gamma, gains[q].alpha * c_S, gains[q].theta if s.start == "warm" else 0.0)
                  for q, c_S in constants]
            rho_draws, c_max = product_rate(Ms), float(max(c_S for _, c_S in constants))
        rho_A = spectral_radius(self.A_T)
        R = self.dead_zone_radius(s.mu)
        R_ref = self.dead_zone_radius(s.mu, self.r_max)
        env = self.envelope(draws, s.iterations, s.mu) if draws and s.start == "cold" else None
        horizon = draws or self.periods
        X = self.certified_bound(M, gain.alpha, gamma, Ph, Pi, horizon) if rho < 1.0 else None
        crossing = self.open_loop_crossing(R_ref, horizon)
        reasons = []
        if rho < 1.0 and X < self.divergence_bound:
            verdict = "certified"
            reasons.append(f"ρ(M) = {rho:.4g} < 1 for every sample set: incrementally exponentially stable, and "
                           f"‖x[k]‖ ≤ {X:.4g} for every k from this x(0) under every reference with |r| ≤ "
                           f"{self.r_max:g}")
        elif rho < 1.0:
            verdict = "certified beyond the divergence bound"
            reasons.append(f"ρ(M) = {rho:.4g} < 1 for every sample set: incrementally exponentially stable, but the "
                           f"bound ‖x[k]‖ ≤ {X:.4g} reaches past sim.divergence_bound = {self.divergence_bound:g}: a "
                           "run may be stopped as unstable although the loop is stable")
        elif crossing is not None:
            verdict = "unstable"
            reasons.append(f"with this reference (|r| ≤ {self.r_max:g}) FISTA returns θ = 0 for every ‖x‖ < "
                           f"{R_ref:.3g}, so from x(0) the run is the open loop x[k+1] = A_T x[k] and crosses "
                           f"sim.divergence_bound = {self.divergence_bound:g} in period k = {crossing}")
        elif env is not None and env.bounded:
            verdict = "bounded on its draws"
            reasons.append(f"along seed {self.seed}'s {draws} draws the linear part decays at {env.rate:.4g} per period "
                           f"and ‖x[k]‖ ≤ E_k ≤ {env.bound.max():.4g} < sim.divergence_bound (of which the "
                           f"thresholds ≤ {s.mu * env.gain_mu.max():.4g} = μ·{env.gain_mu.max():.4g})")
        else:
            verdict = "not certified"
            reasons.append(f"ρ(M) = {rho:.4g} ≥ 1: the incremental condition does not hold (the loop may still be "
                           "stable: the bound is conservative)")
            if env is not None:
                reasons.append(f"along seed {self.seed}'s draws the linear part changes ‖x‖ by {env.rate:.4g} per "
                               f"period and the envelope reaches {env.bound.max():.4g}: not bounded below "
                               f"sim.divergence_bound = {self.divergence_bound:g}")
        if rho_A > 1.0 + UNSTABLE_TOL:
            reasons.append(f"ρ(A_T) = {rho_A:.4g} > 1: no gain bound certifies it (a ≥ ρ(A_T) whatever the controller "
                           + (f"does), and with μ > 0 x = 0 is not asymptotically stable: θ = 0 for ‖x‖ < R = {R:.3g} "
                              "(r = 0), where the loop is the open loop; at best it is practically stable"
                              if s.mu > 0 else "does)"))
        if self.method != "l1":
            reasons.append(f"control.method = {self.method!r}: this is the certificate of the ℓ1 law with the same "
                           "settings; the L2 loop's stability is ρ(F), `cosim stability` without --method l1")
        if s.start == "warm":
            kept = self.n - s.samples - self.A_T.shape[0]
            reasons.append(f"warm start: g_θ = {gain.theta:.4g} ≥ 1 (θ[k−1]'s part in the null space of Φ_S passes "
                           "FISTA unchanged), so no one-period contraction on (x, θ[k−1]) is certified; nor is an "
                           "envelope: with the thresholds taken out, every period's map of (x, θ[k−1]) keeps the "
                           f"{max(kept, 0)}-dimensional (N − K − n_x) part of θ[k−1] that neither Γ nor Φ_S sees "
                           "(eigenvalue 1), so only the thresholds bound it; the envelope covers the cold start")
        if self.outside:
            reasons.append("this configuration is outside the assumptions (" + "; ".join(self.outside) + "): the "
                           "verdict is for the same loop with θ̂ = θ on the LTI model")
        return Certificate(verdict, 1.0 - rho, rho, rho_draws, gain, a, gamma, c, c_max, rho_A, R, name, env,
                           reasons, list(ASSUMPTIONS))


#: channel keys whose non-default value makes θ̂[k] differ from θ[k] (loss, delay, quantisation, a budget)
_LINK = {"loss": 0.0, "delay_s": 0.0, "jitter_s": 0.0, "burst": None, "reorder": 0.0, "corrupt": 0.0,
         "rate_bps": None, "value_coding": "float32", "budget_bits": None, "state_delay_s": 0.0, "state_loss": 0.0,
         "state_rate_bps": None}


def outside_assumptions(cfg: Config) -> list[str]:
    """What in ``cfg`` the certificate does not model (empty: the run is the certified loop)."""
    out = []
    if cfg["channel.enabled"]:
        out += [f"channel.{k} = {cfg['channel.' + k]!r}" for k, v in _LINK.items() if cfg["channel." + k] != v]
        if cfg["channel.value_coding"] == "float32":
            out.append("channel.enabled: θ̂ is θ rounded to float32")
    if cfg["control.compute_s"] not in (0, 0.0):
        out.append(f"control.compute_s = {cfg['control.compute_s']!r} (θ[k] acts after a delay)")
    if cfg["plant.model"] == "fmu" and cfg["plant.fmu"]:
        out.append("plant.fmu: a third-party FMU, certified through its LTI model")
    return out


def comparison_matrix(a: float, gamma: float, gc: float, g_theta: float) -> np.ndarray:
    """M_S of the module docstring from a, γ, g_α c_S and g_θ."""
    return np.array([[a + gamma * gc, gamma * g_theta], [gc, g_theta]])


def product_rate(Ms: list[np.ndarray]) -> float:
    """‖M_{n−1} ⋯ M_0‖_∞^{1/n}: the per-period growth of the comparison system along a draw sequence."""
    v, log = np.ones(2), 0.0
    for M in Ms:
        v = M @ v
        s = v.max()
        if s <= 0.0:
            return 0.0
        log += np.log(s)
        v /= s
    return float(np.exp(log / len(Ms)))
