"""The exact path (``plant.model = "exact"``): the plant node on the closed-form LTI period map.

    x[k+1] = A_T x[k] + Γ_T θ̂[k],     y(kT + iτ) = H(iτ) x[k] + G(iτ) θ̂[k],  i = 0..L

with A_T, Γ_T, H, G from ``lti.PeriodModel`` for the configured DAC (so it is exact for an ideal,
ZOH or FOH DAC alike).  Same interface as ``fmu_plant.FmuPlant``; used for verification against the
FMU and for fast parameter sweeps.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .interface import DacOutput, PeriodTrace
from ..model.lti import PeriodModel, StateSpace


class ExactPlant:
    def __init__(self, plant: StateSpace, dac, x0: np.ndarray):
        real_dac = replace(dac, basis=replace(dac.basis, kind="real"))
        model = PeriodModel(plant, real_dac)
        grid = real_dac.knot_times
        self.A_T, self.Gamma_T = model.A_T, model.Gamma_T
        self.H_grid, self.G_grid = model.H(grid), model.G(grid)
        self.x = np.array(x0, dtype=float)
        self.n_states = plant.n_states

    def state(self) -> np.ndarray:
        return self.x.copy()

    def advance(self, k: int, u: DacOutput) -> PeriodTrace:
        theta = u.theta_real
        y = self.H_grid @ self.x + self.G_grid @ theta
        self.x = self.A_T @ self.x + self.Gamma_T @ theta
        u_grid = u.dac.input_at(theta, u.dac.knot_times)
        return PeriodTrace(y=y, u=u_grid)

    def close(self):
        pass
