"""The DA converter Ψ: θ̂[k] ↦ u_k(t) on one period (paper eq. Psi).

Three kinds, so the controller's model always matches what the plant is fed:

* ``ideal`` — u_k(t) = Σ_m θ̂_m ψ_m(t) exactly (continuous band-limited input).  Only a plant that
  evaluates u at arbitrary times can take it (the exact LTI path, or a Model Exchange FMU).
* ``zoh``   — u held at u_k(iτ) on [iτ, (i+1)τ), τ = T/L.
* ``foh``   — u linear between u_k(iτ) and u_k((i+1)τ) (a Co-Simulation FMU takes this as the held
  value plus the FMI 2.0 input derivative).  Since ψ_m is T-periodic, the last segment ends at
  u_k(T⁻) = u_k(0): the DAC uses only θ̂[k] within period k.

L = ``steps_per_period`` is also the plant's communication step count per period.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np

from .basis import Basis

DAC_KINDS = ("ideal", "zoh", "foh")


@functools.lru_cache(maxsize=32)
def _knot_matrix(dac: "Dac") -> np.ndarray:
    out = Basis(dac.basis.period, dac.basis.harmonics, "real").evaluate(dac.knot_times)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Dac:
    basis: Basis
    kind: str
    steps_per_period: int

    @property
    def step(self) -> float:
        """τ = T / L."""
        return self.basis.period / self.steps_per_period

    @cached_property
    def knot_times(self) -> np.ndarray:
        """iτ for i = 0..L within the period (from integer counters, never accumulated)."""
        return np.arange(self.steps_per_period + 1) * self.step

    @cached_property
    def knot_matrix(self) -> np.ndarray:
        """Real (L+1)×N matrix: u_k(iτ) = knot_matrix[i] · θ̂ (real coordinates); read-only, one per equal DAC
        in a process (a sweep builds a DAC per run)."""
        return _knot_matrix(self)

    def segments(self, theta_real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per communication step i = 0..L−1: the value at the step start and the slope.

        ZOH: (u_k(iτ), 0).  FOH: (u_k(iτ), (u_k((i+1)τ) − u_k(iτ))/τ).  For ``ideal`` the same
        linear interpolant is returned (used only for logging u on the communication grid).
        """
        knots = self.knot_matrix @ theta_real
        values = knots[:-1]
        if self.kind == "zoh":
            return values, np.zeros(values.shape)
        slopes = np.subtract(knots[1:], values)              # np.diff's own subtraction, without its overhead
        slopes /= self.step
        return values, slopes

    def segment_of(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, δ) with t = iτ + δ, δ ∈ (0, τ]: a knot belongs to the segment it ends (left limit).

        Only t = 0 starts segment 0 (δ = 0).  With this convention every recorded sample
        y(iτ), i ≥ 1, is the value at the end of a step — what a Co-Simulation FMU reports after
        doStep — so a ZOH DAC with feedthrough d ≠ 0 gives the same y on every plant path.
        """
        t = np.asarray(t, dtype=float)
        i = np.clip(np.ceil(t / self.step - 1e-9).astype(int) - 1, 0, self.steps_per_period - 1)
        return i, t - i * self.step

    def evaluator(self, theta_real: np.ndarray) -> Callable[[float], float]:
        """u(t) for one scalar t ∈ [0, T]: the values of ``input_at`` without the array overhead,
        for ODE right-hand sides that ask for one time at a time."""
        if self.kind == "ideal":
            T = self.basis.period
            w = self.basis.omegas[1:]
            c0 = float(theta_real[0]) / math.sqrt(T)
            ca, cb = theta_real[1::2] * math.sqrt(2.0 / T), theta_real[2::2] * math.sqrt(2.0 / T)
            return lambda t: c0 + float(ca @ np.cos(w * t) + cb @ np.sin(w * t))
        return self.program_evaluator(*self.segments(theta_real))

    def program_evaluator(self, values: np.ndarray, slopes: np.ndarray) -> Callable[[float], float]:
        """u(t) for one scalar t of the hold program (value, slope) per step: ``program_at`` for a scalar."""
        values, slopes = values.tolist(), slopes.tolist()
        tau, last = self.step, self.steps_per_period - 1

        def u(t: float) -> float:
            i = min(max(math.ceil(t / tau - 1e-9) - 1, 0), last)  # segment_of, for a scalar
            return values[i] + slopes[i] * (t - i * tau)
        return u

    def input_at(self, theta_real: np.ndarray, t: np.ndarray) -> np.ndarray:
        """u(t) the plant receives at times t ∈ [0, T] of the period (left limits at knots, see segment_of)."""
        t = np.asarray(t, dtype=float)
        if self.kind == "ideal":
            return Basis(self.basis.period, self.basis.harmonics, "real").synthesize(theta_real, t)
        return self.program_at(*self.segments(theta_real), t)

    def program_at(self, values: np.ndarray, slopes: np.ndarray, t: np.ndarray) -> np.ndarray:
        """u(t) of a hold program given as (value, slope) per step (left limits at knots)."""
        i, delta = self.segment_of(t)
        return values[i] + slopes[i] * delta
