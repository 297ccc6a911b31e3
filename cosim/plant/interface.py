"""What crosses the plant node's boundary each period: the DAC's output in (``DacOutput``), y and u on the
communication grid out (``PeriodTrace``).  Every plant — the FMU adapter and the exact LTI map — takes
the one and returns the other, so the loop and the HIL plant node treat them alike."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..model.dac import Dac


@dataclass
class DacOutput:
    """What the DAC hands the plant for one period: the step program, and the vectors behind it.

    Steps i < ``switch`` play ``pre_real`` (the command the actuator had before θ̂[k] arrived), steps
    i ≥ ``switch`` play ``theta_real`` (θ̂[k], real coordinates); ``switch`` = 0 is the whole period
    (no delay), ``switch`` = L none of it.  Both vectors go through the same DAC, so the program is
    Ψθ_pre on [0, jτ] and Ψθ̂ after (``cosim.model.delay``).
    """

    theta_real: np.ndarray
    values: np.ndarray   # u(iτ⁺) at the start of step i = 0..L−1
    slopes: np.ndarray   # du/dt on each step (0 for ZOH)
    dac: Dac
    switch: int = 0
    pre_real: np.ndarray | None = None

    @classmethod
    def of(cls, dac: Dac, theta_real: np.ndarray) -> "DacOutput":
        theta_real = np.asarray(theta_real, dtype=float)
        values, slopes = dac.segments(theta_real)
        return cls(theta_real, values, slopes, dac)

    @classmethod
    def switched(cls, dac: Dac, theta_real: np.ndarray, switch: int, pre_real: np.ndarray) -> "DacOutput":
        """``pre_real`` on steps < ``switch``, ``theta_real`` from knot ``switch`` on."""
        if switch <= 0:
            return cls.of(dac, theta_real)
        theta_real = np.asarray(theta_real, dtype=float)
        pre_real = np.asarray(pre_real, dtype=float)
        values, slopes = dac.segments(theta_real)
        pv, ps = dac.segments(pre_real)
        values[:switch], slopes[:switch] = pv[:switch], ps[:switch]
        return cls(theta_real, values, slopes, dac, min(switch, dac.steps_per_period), pre_real)

    @property
    def switch_time(self) -> float:
        """jτ: when θ̂ takes over, from the period start."""
        return self.switch * self.dac.step

    def evaluator(self) -> Callable[[float], float]:
        """u(t) for one scalar t ∈ [0, T] (left limits at knots), for ODE right-hand sides."""
        if self.dac.kind != "ideal":        # a hold DAC's program is its (value, slope) per step, spliced
            return self.dac.program_evaluator(self.values, self.slopes)
        post = self.dac.evaluator(self.theta_real)
        if self.switch == 0:
            return post
        pre, t_switch = self.dac.evaluator(self.pre_real), self.switch_time
        return lambda t: pre(t) if t <= t_switch else post(t)

    def knot_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(u(iτ⁺), u(iτ⁻)) on the knots i = 0..L: the one convention of ``PeriodTrace.u`` and ``u_left``.

        Right limits: the value each step starts from (the value a Co-Simulation FMU is set to at t_i), and at
        i = L, which starts no step of this period, u(T⁻).  Left limits: the value each step ends on, and at
        i = 0, which ends no step of this period, u(0⁺).  They differ where the DAC jumps: at the switch knot
        (θ̂[k] replaces the pre-arrival command) and, for a ZOH DAC, at every knot whose held value changes.
        """
        L, j = self.dac.steps_per_period, self.switch
        if self.dac.kind == "ideal":
            left = self.input_at(self.dac.knot_times)
            right = left.copy()
            if 0 < j < L:                             # θ̂ from knot j on: its value there, not the command before
                right[j] = self.dac.input_at(self.theta_real, self.dac.knot_times[j:j + 1])[0]
            return right, left
        end = self.values[-1] + self.slopes[-1] * self.dac.step            # u(T⁻)
        right = np.empty(L + 1)
        right[:L], right[L] = self.values, end
        if self.dac.kind == "zoh":
            left = np.concatenate(([self.values[0]], self.values))
            left[-1] = end
        else:                                          # FOH is continuous but at the switch: the same values
            left = right.copy()
            if 0 < j < L:
                left[j] = self.values[j - 1] + self.slopes[j - 1] * self.dac.step
        return right, left

    def input_at(self, t: np.ndarray) -> np.ndarray:
        """u at times t ∈ [0, T] of the period (left limits at knots, see ``Dac.segment_of``)."""
        t = np.asarray(t, dtype=float)
        if self.dac.kind != "ideal":
            return self.dac.program_at(self.values, self.slopes, t)
        u = self.dac.input_at(self.theta_real, t)
        if self.switch > 0:
            before = t <= self.switch_time
            u[before] = self.dac.input_at(self.pre_real, t[before])
        return u


@dataclass
class PeriodTrace:
    """y and u on the communication grid of one period, i = 0..L, the same on every plant path.

    ``y``: y(0⁺) at i = 0, then y(iτ⁻), the value at the end of each step (what a Co-Simulation FMU reports
    after doStep).  ``u``: the right limits u(iτ⁺), i < L, and u(T⁻) at i = L; ``u_left``: the left limits
    u(iτ⁻), i ≥ 1, and u(0⁺) at i = 0 (``DacOutput.knot_limits``; they differ only where the DAC jumps).
    ``y_extra``: y at the ``extra_times`` asked of ``advance`` (None otherwise).
    """

    y: np.ndarray
    u: np.ndarray
    u_left: np.ndarray | None = None
    y_extra: np.ndarray | None = None
