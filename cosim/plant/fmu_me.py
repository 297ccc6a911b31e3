"""One period of a Model Exchange FMU: the project integrates ẋ = f(x, u(t)) itself with scipy's
``solve_ivp`` (``method``, ``rtol``, ``atol`` of the plant) and evaluates u(t) from the DAC at the
solver's own times, so any DAC kind (including ``ideal``) is fed exactly as configured."""
from __future__ import annotations

import ctypes

import numpy as np

from .errors import FmuError
from .interface import DacOutput, PeriodTrace


def advance_me(plant, k: int, u: DacOutput, extra_times) -> PeriodTrace:
    """Model Exchange: integrate ẋ = f(x, u(t)) over period k with ``solve_ivp``, u(t) evaluated from the
    DAC at the solver's own times; outputs at the L+1 communication points (and ``extra_times``)."""
    from scipy.integrate import solve_ivp
    L, tau = u.dac.steps_per_period, u.dac.step
    T = u.dac.basis.period
    t0 = k * T
    n = plant.n_me
    x_buf = (ctypes.c_double * n)()
    dx_buf = (ctypes.c_double * n)()
    f, c = plant.fmu, plant.fmu.component
    theta = u.theta_real
    dac = u.dac
    u_of = dac.evaluator(theta)
    set_time = f.fmi3SetTime if plant.fmi3 else f.fmi2SetTime
    set_x = f.fmi3SetContinuousStates if plant.fmi3 else f.fmi2SetContinuousStates
    get_x = f.fmi3GetContinuousStates if plant.fmi3 else f.fmi2GetContinuousStates
    get_dx = f.fmi3GetContinuousStateDerivatives if plant.fmi3 else f.fmi2GetDerivatives

    def set_point(t, x):
        set_time(c, t)
        x_buf[:] = list(x)
        set_x(c, x_buf, n)
        # left limit at the period end: the DAC of period k only knows θ̂[k]
        plant.u_buf[0] = u_of(min(t - t0, T))
        plant.set_u()

    def rhs(t, x):
        set_point(t, x)
        get_dx(c, dx_buf, n)
        return np.frombuffer(dx_buf, dtype=float).copy()

    get_x(c, x_buf, n)
    x0 = np.frombuffer(x_buf, dtype=float).copy()
    rel = np.arange(L + 1) * tau
    if extra_times is not None:
        rel = np.union1d(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))
    t_eval = t0 + rel
    # Hold DACs have kinks at the knots: the step is capped at τ there; ideal is smooth.
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), x0, method=plant.method, t_eval=t_eval,
                    rtol=plant.rtol, atol=plant.atol, max_step=tau if dac.kind != "ideal" else np.inf)
    if not sol.success:
        raise FmuError("solve_ivp", "error", k, plant.log + [sol.message])
    y_all = np.empty(len(t_eval))
    for i, t in enumerate(t_eval):
        set_point(t, sol.y[:, i])
        plant.get_y()
        y_all[i] = plant.y_buf[0]
    set_point(t_eval[-1], sol.y[:, -1])   # leave the FMU at the period end
    if plant.needs_completed_step:
        f.completedIntegratorStep()
    grid_idx = np.searchsorted(rel, np.arange(L + 1) * tau)
    y_extra = None
    if extra_times is not None:
        y_extra = y_all[np.searchsorted(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))]
    u_grid = dac.input_at(theta, np.arange(L + 1) * tau)
    return PeriodTrace(y=y_all[grid_idx], u=u_grid, y_extra=y_extra)
