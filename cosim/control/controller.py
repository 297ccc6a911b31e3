"""The controller K: (k, x[k]) ↦ θ[k] (paper Secs. 2–4).

Every period, from the sampled state x[k] and the reference samples r[k] = [r_k(t_1)..r_k(t_N)]:

* ``l1`` (proposed): draw K of the N grid points uniformly without replacement, sorted
  (i(1) < … < i(K); the selection U is redrawn each period from a seeded generator, ``sampler``:
  ``permutation`` = ``rng.permutation(N)[:K]``, or ``choice`` = ``rng.choice(N, K, replace=False)``, the
  other common convention, so runs can be compared draw for draw with other code), form
  Φ = U G and α = U (r[k] − H x[k]) and run a fixed number of FISTA iterations on
  ‖Φθ − α‖² + μ‖θ‖₁ (eq. J1), from zero (cold) or from θ[k−1] (warm).
* ``l2`` (conventional, eq. l2opt): θ₂ = (μ₂ I + Gᴴ G)⁻¹ Gᴴ (r[k] − H x[k]) on all N points.
* ``l2-truncated``: θ₂ with all but the s_k largest groups set to zero, s_k being the number of
  nonzero groups of the ℓ1 vector of that period (a group = one coefficient in the real basis, a
  conjugate pair or θ₀ in the complex one: the units the channel sends).

Cost scaling (``data_weights``): ``sum`` uses the sums over samples as written; ``integral`` weights
each sample by T/K (ℓ1, K random samples) or T/N (L2, all N grid points) so each data term
approximates ∫₀ᵀ |y_k − r_k|² dt (the continuous cost of Problem 1): the consistent scaling of both
laws. ``nyquist`` weights the ℓ1 samples by the grid spacing h = T/N and keeps eq. (l2opt) unweighted —
a *mixed* reading, equivalent to the written J1 with μ/h in place of μ. h Σ over the K sampled points is
not a Riemann sum of the integral (it covers about K/N of it; the consistent weight is T/K); the weight
is there for what it does: it puts the ℓ1 optimum at the paper's μ ≈ 0.002 while the unweighted L2 law
keeps the paper's stability boundary μ₂ ≈ 0.0005. Under one consistent scaling for both laws the two
claims do not hold together (docs/reproduction.md).

All computation is in the real cos/sin coordinates (``basis``), where the complex basis's
conjugate symmetry is built in; θ is handed out in the configured basis.

The ℓ1 law without delay compensation runs each period in one C call when the kernel is built
(``native.L1Period``: the same sample draws from the same generator, Φ, α, L, FISTA iterations and
basis conversion, in preallocated buffers): the per-period Python and numpy calls around the kernel cost
more than the kernel itself.  It gives the same bits as the general path below (``Controller.l1``),
which remains for the L2 laws, delay compensation and the numpy fallback (tests/control check both).
Only H x[k] (a numpy product, so its rounding stays numpy's) and, with ``step = "sampled"``, L =
``lipschitz(Φ)`` (LAPACK) are left to Python.

Delay compensation (``control.delay_compensation``, ``DelayCompensation``): when θ[k] takes over only at
an actuation delay d̂ after kT and the previous command plays before it, the rows of the fitted problem
are the exact delayed maps of ``cosim.model.delay`` instead of G, and the pre-arrival command's share is
a known term subtracted from α; both the ℓ1 and the L2 law use them.  Off by default (the paper's
problem).  It is not a guaranteed improvement: docs/delays.md measures it, ``cosim stability --delay``
shows where it destabilises the L2 loop.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from ..model.basis import real_to_complex, sample_times
from . import native
from .fista import fista, lipschitz
from ..model.delay import DelayedPeriodModel, pre_arrival_map, switch_knot
from ..model.lti import PeriodModel
from ..model.reference import PeriodSamples

METHODS = ("l1", "l2", "l2-truncated")
_DELAY_CACHE = 64          # switch knots whose delayed maps are kept


@dataclass(frozen=True)
class ControlSettings:
    method: str = "l1"
    samples: int = 33
    sampler: str = "permutation"  # "permutation" | "choice": how the K sample indices are drawn
    mu: float = 0.002
    mu2: float = 0.0005
    iterations: int = 10
    start: str = "cold"           # "cold" | "warm"
    step: str = "sampled"         # Lipschitz constant: "sampled" 2λmax(ΦᵀΦ) | "bound" 2λmax(GᵀG)
    cost_scale: str = "sum"       # "sum" | "integral" | "nyquist"
    grid: str = "closed"          # "closed" | "open"
    truncation: str = "shadow"    # l2-truncated: "shadow" (ℓ1 at the same state) | "history"
    delay_compensation: str = "none"   # "none" | "fixed" | "measured"  (see DelayCompensation)
    delay_s: float = 0.0          # fixed estimate d (and the measured mode's prior)
    delay_quantile: float = 0.9   # measured mode: quantile of the past actuation delays
    pre_arrival: str = "hold"     # what the actuator plays before θ[k] arrives (channel.dropout)
    delay_window: str = "action"  # "action" | "period": the samples θ[k] is fitted on (DelayCompensation)
    horizon: int = 1              # H: periods a plan covers (cosim.control.ppc); 1 = the paper's loop
    terminal_weight: float = 1.0  # ρ of the plan's last period


def group_sizes(theta_real: np.ndarray, kind: str) -> np.ndarray:
    """Magnitude of each transmitted group (see module docstring), in group order."""
    if kind == "real":
        return np.abs(theta_real)
    return np.concatenate([[abs(theta_real[0])], np.hypot(theta_real[1::2], theta_real[2::2])])


def group_count(theta: np.ndarray, kind: str) -> int:
    """The nonzero groups of θ given in the basis ``kind`` — ``count_nonzero(group_sizes(real θ))`` without
    building them: a complex basis's group m is θ_m for m = 0..M (θ₋ₘ is its conjugate), nonzero exactly
    when its cos/sin pair is; a real basis's groups are its coefficients."""
    if kind == "complex" and np.iscomplexobj(theta):
        return int(np.count_nonzero(theta[..., theta.shape[-1] // 2:]))
    return int(np.count_nonzero(group_sizes(np.asarray(theta, dtype=float), kind)))


def truncate_groups(theta_real: np.ndarray, kind: str, keep: int) -> np.ndarray:
    """Keep the ``keep`` largest groups of θ (ties broken by lower index), zero the rest."""
    sizes = group_sizes(theta_real, kind)
    order = np.argsort(-sizes, kind="stable")
    drop = order[max(int(keep), 0):]
    out = theta_real.copy()
    if kind == "real":
        out[drop] = 0.0
    else:
        for g in drop:
            out[[0] if g == 0 else [2 * g - 1, 2 * g]] = 0.0
    return out


def data_weights(cost_scale: str, period: float, n_coeffs: int, samples: int, grid: str) -> tuple[float, float]:
    """Per-sample weights (ℓ1, L2) of the data terms for ``cost_scale`` (module docstring)."""
    if cost_scale == "sum":
        return 1.0, 1.0
    if cost_scale == "integral":
        return period / samples, period / n_coeffs
    if cost_scale == "nyquist":
        return float(sample_times(period, n_coeffs, grid)[1]), 1.0
    raise ValueError(f"control.cost_scale must be 'sum', 'integral' or 'nyquist', got {cost_scale!r}")


def l2_gain(G: np.ndarray, mu2: float, weight: float = 1.0) -> np.ndarray:
    """K₂ = (μ₂ I + w GᵀG)⁻¹ w Gᵀ, so θ₂ = K₂ (r − Hx) (eq. l2opt; w = 1 as written)."""
    n = G.shape[1]
    return np.linalg.solve(mu2 * np.eye(n) + weight * (G.T @ G), weight * G.T)


class Controller:
    """K of the paper.  Call ``step(k, x)`` once per period; returns θ[k] in the basis coordinates."""

    def __init__(self, model: PeriodModel, settings: ControlSettings,
                 reference: Callable[[np.ndarray], np.ndarray], seed: int,
                 truncation_schedule: Sequence[int] | None = None):
        basis = model.basis
        self._fast: native.L1Period | None = None     # the one-call ℓ1 period (set at the end)
        self._fast_drawn = False
        self._fast_block = -1                          # the reference block the kernel reads
        self.settings = settings
        self.kind = basis.kind
        self.period = basis.period
        self.reference = reference
        self.times = sample_times(basis.period, basis.n_coeffs, settings.grid)
        # PeriodModel (closed form from (A, b, c, d)) or identify.IdentifiedModel (plant is None)
        real_model = (model.real_coordinates() if model.plant is None else
                      PeriodModel.shared(model.plant, replace(model.dac, basis=replace(basis, kind="real"))))
        G, H = real_model.G(self.times), real_model.H(self.times)
        n = basis.n_coeffs
        # Data-term weights √w: ℓ1 uses K samples (w = T/K), L2 all N grid points (w = T/N).
        w_l1, w_l2 = (np.sqrt(w) for w in data_weights(settings.cost_scale, basis.period, n,
                                                           settings.samples, settings.grid))
        self.weight = w_l1 if settings.method == "l1" else w_l2
        self.G, self.H = w_l1 * G, w_l1 * H          # the ℓ1 problem's rows, weighted
        self.w_l1 = w_l1
        self.rng = np.random.default_rng(seed)
        self.L_bound = lipschitz(self.G)
        self.theta_prev = np.zeros(n)
        self.schedule = truncation_schedule
        self.w_l2 = w_l2
        if settings.method != "l1":
            # θ₂ = (μ₂I + w GᵀG)⁻¹ w Gᵀ (r − Hx), solved once for the gain K₂.
            self.K2 = l2_gain(G, settings.mu2, w_l2 ** 2)
            self.H_l2 = H
        # The C kernel runs the same iteration ~5x faster; numpy is the reference and the fallback.
        self.solve = native.fista_native if native.available() else fista
        self.last_samples = None
        self._reference = PeriodSamples(self.reference, self.period, self.times)
        self.last_l1_groups: int | None = None
        self.delay = DelayCompensation(real_model, settings, self.times, G, H) \
            if settings.delay_compensation != "none" else None
        self.theta_sent = np.zeros(n)
        self.last_delay_knot = 0
        self._out_dtype = complex if self.kind == "complex" else float
        self.ppc = None
        if settings.horizon > 1:                      # a plan of H periods per period (cosim.control.ppc)
            from .ppc import PlanController
            self.ppc = PlanController(G, H, np.asarray(real_model.A_T), np.asarray(real_model.Gamma_T), settings,
                                      self.weight, self.rng, self.kind,
                                      solve=native.fista_native if native.available() else None)
        if settings.method == "l1" and self.delay is None and self.ppc is None:
            self._fast = self._native_period()
            if self._fast is not None:
                self._fast.theta[:] = self._theta_prev

    def _native_period(self) -> "native.L1Period | None":
        """The one-call ℓ1 period, if the kernel is built and draws what this numpy draws (else None)."""
        s, n = self.settings, self.G.shape[0]
        if not native.available() or not native.draws_match_numpy(n, s.samples, s.sampler):
            return None
        try:
            return native.L1Period(self.G, samples=s.samples, sampler=s.sampler, mu=s.mu, iterations=s.iterations,
                                   groups=self.kind, warm=s.start == "warm", weight=self.w_l1, L=self.L_bound,
                                   rng=self.rng, out_complex=self.kind == "complex", gather_phi=s.step == "sampled")
        except (TypeError, ValueError):    # settings the general path handles (or rejects) itself
            return None

    # -- state shared by both paths (the one-call period keeps it in its C buffers) ------------------
    @property
    def rng(self) -> np.random.Generator:
        """The generator of the sample draws."""
        return self._rng

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self._rng = rng
        if self._fast is not None:
            self._fast.set_generator(rng)

    @property
    def theta_prev(self) -> np.ndarray:
        """θ[k−1] of the ℓ1 law, real coordinates: the warm start."""
        return self._fast.theta.copy() if self._fast is not None else self._theta_prev

    @theta_prev.setter
    def theta_prev(self, theta: np.ndarray) -> None:
        if self._fast is not None:
            self._fast.theta[:] = theta
        else:
            self._theta_prev = theta

    @property
    def theta_sent(self) -> np.ndarray:
        """θ[k−1], real coordinates: what the actuator plays until θ[k] arrives (delay compensation)."""
        return self._fast.theta.copy() if self._fast is not None else self._theta_sent

    @theta_sent.setter
    def theta_sent(self, theta: np.ndarray) -> None:
        self._theta_sent = theta

    @property
    def last_samples(self) -> np.ndarray | None:
        """i(1) < … < i(K) of the last ℓ1 period (None before the first)."""
        if self._fast is not None and self._fast_drawn:
            return self._fast.idx.copy()
        return self._last_samples

    @last_samples.setter
    def last_samples(self, idx: np.ndarray | None) -> None:
        if self._fast is not None and idx is not None and len(idx) == len(self._fast.idx):
            self._fast.idx[:] = idx
            self._fast_drawn = True
        else:
            self._fast_drawn = False
            self._last_samples = idx

    # -- one period ------------------------------------------------------------------------------
    def reference_samples(self, k: int) -> np.ndarray:
        """r[k]: the reference at kT + t_n (absolute time from integer k), from blocks of periods evaluated at
        once (``PeriodSamples``); the C kernel reads the same block."""
        row = self._reference_row(k)
        return self._reference.rows[row]

    def _reference_row(self, k: int) -> int:
        """Period k's row in the reference block held (``PeriodSamples.load``), the C kernel given a new block."""
        ref = self._reference
        row = ref.load(k)
        if self._fast is not None and self._fast_block != ref.index:
            self._fast.set_reference(ref.rows)
            self._fast_block = ref.index
        return row

    def draw_samples(self) -> np.ndarray:
        """i(1) < … < i(K): K distinct grid indices, uniform, redrawn every period (``sampler``)."""
        n, K = self.G.shape[0], self.settings.samples
        if self.settings.sampler == "choice":
            return np.sort(self.rng.choice(n, K, replace=False))
        return np.sort(self.rng.permutation(n)[:K])

    def l1(self, k: int, x: np.ndarray) -> np.ndarray:
        s = self.settings
        idx = self.draw_samples()
        self.last_samples = idx
        if self.delay is None or self.last_delay_knot == 0:
            Phi = self.G[idx]
            alpha = self.w_l1 * self.reference_samples(k)[idx] - self.H[idx] @ x
            L_bound = self.L_bound
        else:   # θ[k] acts from d̂ on; the pre-arrival command's share is a known term
            maps = self.delay.maps(self.last_delay_knot)
            Phi = self.w_l1 * maps.R[idx]
            alpha = self.w_l1 * maps.target(self, k, x, self.delay.P @ self.theta_sent)[idx]
            L_bound = maps.L_bound(self.w_l1)
        L = lipschitz(Phi) if s.step == "sampled" else L_bound
        theta0 = self.theta_prev if s.start == "warm" else None
        if L <= 0.0:    # θ acts on none of the fitted samples (delay compensation with d̂ = T): only μ‖θ‖₁ is left
            theta = np.zeros(Phi.shape[1])
        else:
            theta = self.solve(Phi, alpha, s.mu, s.iterations, L, theta0, groups=self.kind)
        self.theta_prev = theta
        return theta

    def l2(self, k: int, x: np.ndarray) -> np.ndarray:
        if self.delay is None or self.last_delay_knot == 0:
            return self.K2 @ (self.reference_samples(k) - self.H_l2 @ x)
        maps = self.delay.maps(self.last_delay_knot)
        return maps.K2(self.settings.mu2, self.w_l2 ** 2) @ maps.target(self, k, x, self.delay.P @ self.theta_sent)

    def step_real(self, k: int, x: np.ndarray) -> np.ndarray:
        """θ[k] in real cos/sin coordinates."""
        method = self.settings.method
        if method == "l1":
            return self.l1(k, x)
        theta2 = self.l2(k, x)
        if method == "l2":
            return theta2
        if self.schedule is not None:
            keep = self.schedule[k] if k < len(self.schedule) else self.schedule[-1]
        else:
            keep = int(np.count_nonzero(group_sizes(self.l1(k, x), self.kind)))
        self.last_l1_groups = keep
        return truncate_groups(theta2, self.kind, keep)

    def step(self, k: int, x: np.ndarray) -> np.ndarray:
        fast = self._fast
        if fast is not None:    # = self.l1(k, x) in the configured basis, in one C call (module docstring)
            row = self._reference_row(k)
            np.matmul(self.H, x, out=fast.hx)          # H x[k] on all n points; the kernel takes U(·)
            theta = np.empty(fast.theta.size, self._out_dtype)
            L = None
            if fast.phi is None:                      # step = "bound": the constant L
                code = fast.raw_period(fast.address, row, native.address(theta))
            else:                                     # step = "sampled": L = 2λmax(ΦᵀΦ) by LAPACK, as l1()
                code = fast.raw_sample(fast.address, row)
                if not code:
                    L = lipschitz(fast.phi)
                    code = fast.raw_solve(fast.address, L, native.address(theta))
            if code:
                fast.fail(code, L)
            self._fast_drawn = True
            return theta
        if self.delay is not None:
            self.last_delay_knot = self.delay.knot()
        theta = self.step_real(k, x)
        self.theta_sent = theta
        return real_to_complex(theta) if self.kind == "complex" else theta

    def plan(self, k: int, x: np.ndarray) -> np.ndarray:
        """Θ[k] = (θ[k|k], …, θ[k+H−1|k]) as an H × N array in the configured basis (``cosim.control.ppc``);
        with H = 1 the single row is ``step(k, x)``, today's θ[k] bit for bit."""
        if self.ppc is None:
            return self.step(k, x)[None, :]
        ks = k + np.arange(self.ppc.horizon)
        r = self.reference(ks[:, None] * self.period + self.times[None, :]).ravel()
        knot = self.delay.knot() if self.delay is not None else 0
        self.last_delay_knot = knot
        plan = self.ppc.plan(x, r, knot, self.delay)
        self.last_samples = self.ppc.last_samples
        self.theta_sent = plan[0]
        return np.array([real_to_complex(t) for t in plan]) if self.kind == "complex" else plan

    def output_map(self) -> np.ndarray:
        """The forced sampled outputs a command causes (real coordinates): the plan's stacked R
        (``cosim.control.ppc``), or the grid rows G of one period (uniformly weighted)."""
        return self.ppc.R if self.ppc is not None else self.G

    def observe_delay(self, delay_s: float | None) -> None:
        """The actuation delay of the period just played (None: θ[k] never arrived), as an acknowledgement
        would report it; the measured compensation estimates d from these."""
        if self.delay is not None and delay_s is not None:
            self.delay.observed.append(float(delay_s))


class DelayCompensation:
    """The controller's model of a delayed actuation (``cosim.model.delay``): θ[k] takes over at d̂.

    d̂ is ``delay_s`` (fixed) or the ``delay_quantile`` of the actuation delays observed so far (measured;
    ``delay_s`` until the first one), rounded up to the DAC knot the actuator switches at.  Before d̂ the
    pre-arrival command θ_pre = P θ[k−1] plays (the controller assumes its last command arrived; it cannot
    know otherwise), a known term.  Which samples θ[k] is fitted on (``delay_window``):

    * ``period`` — period k only: y_k(t_n) = H x[k] + G_prev θ_pre + G_d θ for every grid point t_n; the
      points t_n ≤ d̂ do not depend on θ (their rows are zero);
    * ``action`` — the interval θ[k] acts on, (kT + d̂, (k+1)T + d̂]: grid points t_n > d̂ of period k as
      above, and t_n ≤ d̂ of period k+1, where θ[k] still plays as the next pre-arrival command:
      y_{k+1}(t_n) = H(t_n) x[k+1] + G(t_n) P θ with x[k+1] = A_T x + (Γ_T − Γ_d) θ_pre + Γ_d θ.
      With d̂ = 0 both are the paper's problem.
    """

    def __init__(self, model: PeriodModel, settings: ControlSettings, times: np.ndarray,
                 G: np.ndarray | None = None, H: np.ndarray | None = None):
        self.settings, self.times = settings, times
        # the undelayed maps at the grid points, from the caller if it has them (unweighted)
        self.G = model.G(times) if G is None else G
        self.H = model.H(times) if H is None else H
        self.dac = model.dac
        self.delayed = DelayedPeriodModel(model)
        self.P = pre_arrival_map(model.dac, settings.pre_arrival)
        self.observed: list[float] = []
        self._maps: OrderedDict[int, DelayedMaps] = OrderedDict()

    def estimate_s(self) -> float:
        s = self.settings
        if s.delay_compensation == "measured" and self.observed:
            return float(np.quantile(self.observed, s.delay_quantile))
        return s.delay_s

    def knot(self) -> int:
        return switch_knot(self.estimate_s(), self.dac.step, self.dac.steps_per_period)

    def maps(self, j: int) -> "DelayedMaps":
        if j not in self._maps:
            self._maps[j] = self._build(j)
            if len(self._maps) > _DELAY_CACHE:
                self._maps.popitem(last=False)
        self._maps.move_to_end(j)
        return self._maps[j]

    def _build(self, j: int) -> "DelayedMaps":
        d, model, t, G, H = j * self.dac.step, self.delayed.model, self.times, self.G, self.H
        G_post = self.delayed.G_post(t, d, G)
        R, known, Hx = G_post.copy(), G - G_post, H.copy()
        nxt = np.zeros(t.size, dtype=bool)
        if self.settings.delay_window == "action":
            nxt = t <= d
            Gamma_d = self.delayed.Gamma_post(d)
            R[nxt] = H[nxt] @ Gamma_d + G[nxt] @ self.P
            known[nxt] = H[nxt] @ (model.Gamma_T - Gamma_d)
            Hx[nxt] = H[nxt] @ model.A_T
        return DelayedMaps(R, known, Hx, nxt)


@dataclass
class DelayedMaps:
    """One switch knot's fitting problem on the N grid points: rows R θ ≈ r − Hx x − known θ_pre."""
    R: np.ndarray           # N × N: each point's response to θ[k]
    known: np.ndarray       # N × N: ... to θ_pre
    Hx: np.ndarray          # N × ν: ... to x[k]
    next_period: np.ndarray  # points taken from period k+1 (their reference is r_{k+1})
    _cache: dict = field(default_factory=dict, repr=False)   # the gains below, by their arguments

    def target(self, ctrl: "Controller", k: int, x: np.ndarray, theta_pre: np.ndarray) -> np.ndarray:
        r = ctrl.reference_samples(k)
        if self.next_period.any():
            r = np.where(self.next_period, ctrl.reference_samples(k + 1), r)
        return r - self.Hx @ x - self.known @ theta_pre

    def L_bound(self, w: float) -> float:
        key = ("L", w)
        if key not in self._cache:
            self._cache[key] = lipschitz(w * self.R)
        return self._cache[key]

    def K2(self, mu2: float, weight: float) -> np.ndarray:
        key = ("K2", mu2, weight)
        if key not in self._cache:
            self._cache[key] = l2_gain(self.R, mu2, weight)
        return self._cache[key]
