"""The plant P as an LTI system and its exact response maps over one period.

P (paper eq. plant, with an optional feedthrough d):  ẋ = A x + b u,  y = cᵀ x + d u.

Over one period with x(0) = x[k] and input u_k = Ψ θ[k] (see ``dac``), linearity gives, for any
times t in [0, T]:

    y(t) = H(t) x[k] + G(t) θ[k],        x[k+1] = A_T x[k] + Γ_T θ[k],   A_T = e^{AT}.

With t = t_1..t_N these are the paper's H (rows cᵀ e^{A t_n}) and G ((G)_{nm} = ⟨φ_n, ψ_m⟩, the
response at t_n to ψ_m from zero state).  Everything is computed from closed forms and matrix
exponentials, never an ODE solver:

* ideal DAC, input ψ_m(t) = e^{jωt}/√T with jω ∉ spec(A):
      x(t) = (e^{jωt} I − e^{At}) (jωI − A)⁻¹ b / √T
  (otherwise the top-right block of exp([[A, b], [0, jω]] t)/√T);
* ZOH/FOH DAC at step τ: one exponential of the augmented matrix
      exp([[A, b, 0], [0, 0, 1], [0, 0, 0]] δ) = [[e^{Aδ}, Γ0(δ), Γ1(δ)], ...]
  propagates x through each segment u(s) = u_i + s_i (s − iτ) exactly:
      x(iτ + δ) = e^{Aδ} x(iτ) + Γ0(δ) u_i + Γ1(δ) s_i.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import expm

from .basis import Basis
from .dac import Dac


@dataclass(frozen=True, eq=False)
class StateSpace:
    """SISO state space (A, b, c, d)."""

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float = 0.0

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {A.shape}")
        object.__setattr__(self, "A", A)
        for name in ("b", "c"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,):
                raise ValueError(f"{name} must have {n} entries (the size of A), got {v.size}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "d", float(self.d))

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def segment_exp(self, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e^{Aδ}, Γ0(δ), Γ1(δ)) from one exponential of the augmented matrix (module docstring)."""
        n = self.n_states
        Z = np.zeros((n + 2, n + 2))
        Z[:n, :n] = self.A
        Z[:n, n] = self.b
        Z[n, n + 1] = 1.0
        E = expm(Z * delta)
        return E[:n, :n], E[:n, n], E[:n, n + 1]

    def free_response(self, times: np.ndarray) -> np.ndarray:
        """Rows cᵀ e^{A t}: the output from initial state x with zero input (paper's H)."""
        return np.array([self.c @ expm(self.A * t) for t in np.asarray(times, dtype=float)])


def paper_plant(alpha: float = 5.0, beta: float = 10.0) -> StateSpace:
    """The paper's plant: A = [[0, 1], [−αβ, −α−β]], b = [0, 1], c = [−α, 1]."""
    return StateSpace(A=[[0.0, 1.0], [-alpha * beta, -alpha - beta]], b=[0.0, 1.0], c=[-alpha, 1.0])


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


_SHARED: dict[tuple, "PeriodModel"] = {}
_KEPT = 32          # models kept per process (a sweep over plants or DACs evicts the oldest)
_MEMO_KEPT = 8      # G and H matrices kept per model (by their times)


class PeriodModel:
    """Exact maps of plant + DAC over one period, in the coordinates of ``dac.basis``.

    ``G(times)`` and ``H(times)`` are computed once per set of times and returned read-only;
    ``PeriodModel.shared`` gives every run of a process the same model of one (plant, DAC), so the
    runs of a sweep build the maps once (a paper-size G costs ≈ 15 ms, a third of a 101-period run).
    """

    def __init__(self, plant: StateSpace, dac: Dac):
        self.plant = plant
        self.dac = dac
        self.basis: Basis = dac.basis
        self._memo: dict[tuple, np.ndarray] = {}
        self.delayed = None         # its DelayedPeriodModel, kept with it by ``cosim.model.delay.delayed_of``

    @property
    def feedthrough(self) -> float:
        """d: how much a jump of u moves y at once (``cosim.model.metrics.PeriodError``)."""
        return self.plant.d

    @classmethod
    def shared(cls, plant: StateSpace, dac: Dac) -> "PeriodModel":
        """The process's model of (plant, DAC), made on first use."""
        key = (plant.A.tobytes(), plant.b.tobytes(), plant.c.tobytes(), plant.d, plant.A.shape, dac)
        model = _SHARED.get(key)
        if model is None:
            if len(_SHARED) >= _KEPT:
                _SHARED.pop(next(iter(_SHARED)))
            model = _SHARED[key] = cls(plant, dac)
        return model

    def _memoised(self, name: str, times: np.ndarray, make) -> np.ndarray:
        times = np.asarray(times, dtype=float)
        key = (name, times.shape, times.tobytes())
        hit = self._memo.get(key)
        if hit is None:
            hit = _read_only(np.asarray(make(times)))
            if len(self._memo) >= _MEMO_KEPT:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = hit
        return hit

    # -- the maps ---------------------------------------------------------------------------------
    def H(self, times: np.ndarray) -> np.ndarray:
        """len(times) × ν free-response matrix (read-only)."""
        return self._memoised("H", times, self.plant.free_response)

    def G(self, times: np.ndarray) -> np.ndarray:
        """len(times) × N forced-response matrix (response at each time to each basis function; read-only)."""
        return self._memoised("G", times, lambda t: self.basis.columns_from_half(self._forced_half(t)))

    @cached_property
    def A_T(self) -> np.ndarray:
        """e^{AT} (read-only)."""
        return _read_only(expm(self.plant.A * self.basis.period))

    @cached_property
    def Gamma_T(self) -> np.ndarray:
        """ν × N: the state at t = T from zero state for each basis function (read-only)."""
        return _read_only(self.basis.columns_from_half(self._end_state_half()))

    def state(self, t: float) -> np.ndarray:
        """ν × N: x(t) for t ∈ [0, T] from zero state for each basis function (the DAC's full program)."""
        half = self._ideal_state_half(t) if self.dac.kind == "ideal" else self._hold_state_half(t)[0]
        return self.basis.columns_from_half(half)

    # -- ideal DAC: closed form -------------------------------------------------------------------
    @cached_property
    def _resolvent_b(self) -> np.ndarray:
        """w_m = (jω_m I − A)⁻¹ b for m = 0..M, shape ν × (M+1); NaN columns near resonance.

        The closed form subtracts e^{jωt}w and e^{At}w, so it loses about log10(1/δ) digits when jω is
        a relative distance δ = min|jω − λ(A)| / max(1, |ω|, ‖A‖) from an eigenvalue; below
        δ = 1e-4 (≥ 1e-12 relative error otherwise) those harmonics use the augmented exponential.
        """
        A, n = self.plant.A, self.plant.n_states
        eig = np.linalg.eigvals(A)
        scale_A = np.linalg.norm(A, 2)
        W = np.full((n, self.basis.harmonics + 1), np.nan, dtype=complex)
        for m, w in enumerate(self.basis.omegas):
            delta = np.min(np.abs(1j * w - eig)) / max(1.0, abs(w), scale_A)
            if delta > 1e-4:
                W[:, m] = np.linalg.solve(1j * w * np.eye(n) - A, self.plant.b)
        return W

    def _ideal_state_half(self, t: float) -> np.ndarray:
        """x(t) from zero state for each ψ_m, m = 0..M (ν × (M+1))."""
        A, b, n = self.plant.A, self.plant.b, self.plant.n_states
        W = self._resolvent_b
        eAt = expm(A * t)
        X = (np.exp(1j * self.basis.omegas * t) * W - eAt @ W) / np.sqrt(self.basis.period)
        for m in np.flatnonzero(np.isnan(W[0])):  # resonant harmonic: augmented exponential
            Z = np.zeros((n + 1, n + 1), dtype=complex)
            Z[:n, :n] = A
            Z[:n, n] = b
            Z[n, n] = 1j * self.basis.omegas[m]
            X[:, m] = expm(Z * t)[:n, n] / np.sqrt(self.basis.period)
        return X

    # -- hold DACs: exact segment propagation -----------------------------------------------------
    @cached_property
    def _hold_knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment values, slopes (L × (M+1)) and knot states X_i (L+1 × ν × (M+1)) per ψ_m."""
        dac = self.dac
        knots = self.basis.half_complex(dac.knot_times)
        values = knots[:-1]
        slopes = np.zeros_like(values) if dac.kind == "zoh" else np.diff(knots, axis=0) / dac.step
        Ad, g0, g1 = self.plant.segment_exp(dac.step)
        X = np.zeros((dac.steps_per_period + 1, self.plant.n_states, values.shape[1]), dtype=complex)
        for i in range(dac.steps_per_period):
            X[i + 1] = Ad @ X[i] + np.outer(g0, values[i]) + np.outer(g1, slopes[i])
        return values, slopes, X

    def _hold_state_half(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x(t), u(t)) from zero state for each ψ_m under the hold DAC (left limits at knots)."""
        values, slopes, X = self._hold_knots
        tau = self.dac.step
        seg, off = self.dac.segment_of(np.array([t]))
        i, delta = int(seg[0]), float(off[0])
        if abs(delta) < 1e-12 * tau:
            return X[i], values[i]
        if abs(delta - tau) < 1e-12 * tau:
            return X[i + 1], values[i] + slopes[i] * tau
        Ad, g0, g1 = self.plant.segment_exp(delta)
        x = Ad @ X[i] + np.outer(g0, values[i]) + np.outer(g1, slopes[i])
        return x, values[i] + slopes[i] * delta

    def _forced_half(self, times: np.ndarray) -> np.ndarray:
        c, d = self.plant.c, self.plant.d
        out = np.empty((times.size, self.basis.harmonics + 1), dtype=complex)
        for row, t in enumerate(times):
            if self.dac.kind == "ideal":
                x = self._ideal_state_half(t)
                u = self.basis.half_complex(np.array([t]))[0]
            else:
                x, u = self._hold_state_half(t)
            out[row] = c @ x + d * u
        return out

    def _end_state_half(self) -> np.ndarray:
        if self.dac.kind == "ideal":
            return self._ideal_state_half(self.basis.period)
        return self._hold_knots[2][-1]
