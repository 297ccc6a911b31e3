"""The actuator at the plant: θ̂[k] acts when it has arrived, the previous command plays until then.

Per period k the actuator is told what arrived (θ̂[k] in real coordinates, or nothing) and when (the
arrival of its last frame, offset from kT).  It switches at the first DAC knot jτ at or after the
arrival (a Co-Simulation FMU changes its input only at a communication point; every plant path uses the
same instant), and before the switch — for the whole period when nothing arrived in it — it plays the
pre-arrival command chosen by ``channel.dropout``:

* ``hold`` — the command that was playing continues: its periodic waveform Ψθ_prev (ψ_m is
  T-periodic, so the previous period's u goes on as it was);
* ``last_value`` — the last value u_{k−1}(T⁻) is held: the constant vector √T u e₀ of the basis;
* ``zero`` — u = 0.

Each rule is a vector played through the same DAC, θ_pre = P θ_prev (P = I, √T e₀ ℓᵀ with ℓᵀθ the
program's last value, or 0), so the plant and the controller's model treat all three alike.  After a
period the actuator keeps θ̂[k] if it arrived, else θ_pre.  With an ideal channel (arrival at kT) the
switch is knot 0 and the period is exactly the paper's.

Plans (packetized predictive control, ``control.horizon = H``; ``program_plan``): the actuator keeps the
newest plan that arrived, Θ[p] = (θ[p|p], …, θ[p+H−1|p]).  In period k the pre-arrival command is that plan's
entry for k, θ[k|p], while p < k ≤ p + H − 1; only when the plan is exhausted (k ≥ p + H) does the
``channel.dropout`` rule apply.  A new plan Θ[k] switches in at its knot as above, its entry θ[k|k].
``source`` says what played at the period's end: (p, k − p) of a plan's entry, or None for the dropout rule.
With H = 1 every plan is exhausted after its own period and this is ``program``.
"""
from __future__ import annotations

import numpy as np

from ..model.basis import real_coordinates, real_to_complex
from ..model.dac import Dac
from ..model.delay import pre_arrival_map, switch_knot
from .interface import DacOutput

class Actuator:
    """Builds each period's ``DacOutput`` from what arrived and when (module docstring).

    ``kind`` is the basis of the vectors it is handed (θ̂ as decoded); ``played`` is the period's vector in
    that basis: θ̂[k] if it arrived, else the pre-arrival vector (the very vector held, for ``hold``).
    """

    def __init__(self, dac: Dac, rule: str = "hold", kind: str = "real"):
        self.dac, self.rule, self.kind = dac, rule, kind
        self.P = pre_arrival_map(dac, rule)
        self.playing = np.zeros(dac.basis.n_coeffs)      # real coordinates; zeros before any command
        self.played = self._in_basis(self.playing)
        self.switch: int | None = None                   # knot of the last switch (None: nothing arrived)
        self.plan: np.ndarray | None = None              # the newest plan (rows in real coordinates), its first
        self.plan_hat: np.ndarray | None = None          # period and its rows as decoded
        self.plan_first: int | None = None
        self.source: tuple[int, int] | None = None       # (p, entry) that played at the end of the period

    def _in_basis(self, theta_real: np.ndarray) -> np.ndarray:
        return real_to_complex(theta_real) if self.kind == "complex" else theta_real.copy()

    def pre_arrival(self) -> np.ndarray:
        """θ_pre for the coming period (real coordinates)."""
        if self.rule == "hold":
            return self.playing.copy()
        return self.P @ self.playing

    def program(self, theta_hat: np.ndarray | None, arrival_s: float | None) -> DacOutput:
        """The period's DAC output: θ̂ from the knot at or after ``arrival_s``, θ_pre before it.

        ``theta_hat`` (in the basis ``kind``) None — nothing arrived in the period: θ_pre for all of it.
        """
        if theta_hat is None or arrival_s is None:
            pre = self.pre_arrival()
            self.switch = None
            if self.rule != "hold":
                self.played = self._in_basis(pre)
            self.playing = pre
            return DacOutput.of(self.dac, pre)
        theta_real = real_coordinates(theta_hat, self.kind)
        j = switch_knot(arrival_s, self.dac.step, self.dac.steps_per_period)
        pre = self.pre_arrival() if j > 0 else None        # θ̂ from knot 0: no pre-arrival command plays
        self.switch, self.playing, self.played = j, theta_real, theta_hat
        return DacOutput.of(self.dac, theta_real) if pre is None else DacOutput.switched(self.dac, theta_real, j, pre)

    def program_plan(self, k: int, plan_hat: np.ndarray | None, arrival_s: float | None) -> DacOutput:
        """Period k's DAC output under a plan buffer (module docstring): the new plan Θ[k] (H rows in the basis
        ``kind``, or None) from its knot, before it the buffered plan's entry for k, else the dropout rule."""
        entry = None if self.plan is None else k - self.plan_first
        buffered = entry is not None and 0 < entry < len(self.plan)
        pre = self.plan[entry].copy() if buffered else self.pre_arrival()
        if plan_hat is None or arrival_s is None:
            self.switch = None
            if buffered:
                self.played, self.source = self.plan_hat[entry].copy(), (self.plan_first, entry)
            else:
                if self.rule != "hold":
                    self.played = self._in_basis(pre)
                self.source = None
            self.playing = pre
            return DacOutput.of(self.dac, pre)
        rows = np.array([real_coordinates(row, self.kind) for row in plan_hat])
        j = switch_knot(arrival_s, self.dac.step, self.dac.steps_per_period)
        self.plan, self.plan_hat, self.plan_first, self.source = rows, np.array(plan_hat), k, (k, 0)
        self.switch, self.playing, self.played = j, rows[0], self.plan_hat[0]
        return DacOutput.switched(self.dac, rows[0], j, pre)

    @property
    def actuation_delay_s(self) -> float | None:
        """jτ of the last period: when θ̂ took over (None: nothing arrived, the pre-arrival rule played)."""
        return None if self.switch is None else self.switch * self.dac.step
