"""The exact path (``plant.model = "exact"``): the plant node on the closed-form LTI period map.

    x[k+1] = A_T x[k] + Γ_T θ̂[k],     y(kT + iτ) = H(iτ) x[k] + G(iτ) θ̂[k],  i = 0..L

with A_T, Γ_T, H, G from ``lti.PeriodModel`` for the configured DAC (so it is exact for an ideal,
ZOH or FOH DAC alike).  When θ̂[k] takes over at knot j (a delayed arrival), the pre-arrival command
θ_pre plays before it and the maps of ``cosim.model.delay`` add the switched part:
y = H x + G θ_pre + G_j (θ̂ − θ_pre), x[k+1] = A_T x + Γ_T θ_pre + Γ_j (θ̂ − θ_pre).  Same interface as ``fmu_plant.FmuPlant``; used for verification against the
FMU and for fast parameter sweeps: the maps of one plant and DAC are built once per process.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .interface import DacOutput, PeriodTrace
from ..model.delay import delayed_of
from ..model.lti import PeriodModel, StateSpace


def _maps(plant: StateSpace, real_dac) -> tuple:
    """(A_T, Γ_T, H on the grid, G on the grid, the delayed maps) of ``plant`` under ``real_dac``: those of
    the process's shared model, so every run of a sweep builds them once (read-only arrays)."""
    model = PeriodModel.shared(plant, real_dac)
    grid = real_dac.knot_times
    return model.A_T, model.Gamma_T, model.H(grid), model.G(grid), delayed_of(model)


class ExactPlant:
    def __init__(self, plant: StateSpace, dac, x0: np.ndarray):
        real_dac = replace(dac, basis=replace(dac.basis, kind="real"))
        self.A_T, self.Gamma_T, self.H_grid, self.G_grid, self.delayed = _maps(plant, real_dac)
        self.x = np.array(x0, dtype=float)
        self.n_states = plant.n_states

    def state(self) -> np.ndarray:
        return self.x.copy()

    def advance(self, k: int, u: DacOutput) -> PeriodTrace:
        theta = u.theta_real
        if u.switch == 0:
            y = self.H_grid @ self.x + self.G_grid @ theta
            self.x = self.A_T @ self.x + self.Gamma_T @ theta
        else:
            pre = u.pre_real
            y_post, x_post = self.delayed.post_on_knots(u.switch, theta - pre, self.G_grid)
            y = self.H_grid @ self.x + self.G_grid @ pre + y_post
            self.x = self.A_T @ self.x + self.Gamma_T @ pre + x_post
        u_right, u_left = u.knot_limits()
        return PeriodTrace(y=y, u=u_right, u_left=u_left)

    def close(self):
        pass
