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
    dac = u.dac
    u_of = u.evaluator()
    set_time = f.fmi3SetTime if plant.fmi3 else f.fmi2SetTime
    set_x = f.fmi3SetContinuousStates if plant.fmi3 else f.fmi2SetContinuousStates
    get_x = f.fmi3GetContinuousStates if plant.fmi3 else f.fmi2GetContinuousStates
    get_dx = f.fmi3GetContinuousStateDerivatives if plant.fmi3 else f.fmi2GetDerivatives

    def set_point(t, x, u_fn=u_of):
        set_time(c, t)
        x_buf[:] = list(x)
        set_x(c, x_buf, n)
        # left limit at the period end: the DAC of period k only knows θ̂[k]
        plant.u_buf[0] = u_fn(min(t - t0, T))
        plant.set_u()

    def rhs_with(u_fn):
        def rhs(t, x):
            set_point(t, x, u_fn)
            get_dx(c, dx_buf, n)
            return np.frombuffer(dx_buf, dtype=float).copy()
        return rhs

    get_x(c, x_buf, n)
    x0 = np.frombuffer(x_buf, dtype=float).copy()
    rel = np.arange(L + 1) * tau
    if extra_times is not None:
        rel = np.union1d(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))
    t_eval = t0 + rel
    # Hold DACs have kinks at the knots: the step is capped at τ there; ideal is smooth.  A switch to
    # θ̂[k] inside the period (a delayed arrival) is a jump: integrate up to it and on from it, the
    # second piece with θ̂[k]'s own u(t) so no solver stage sees the pre-arrival value after the switch.
    max_step = tau if dac.kind != "ideal" else np.inf
    end = rel[-1]
    pieces = [(0.0, end, u_of)]
    if 0 < u.switch < L:
        pieces = [(0.0, u.switch_time, u_of), (u.switch_time, end, dac.evaluator(u.theta_real))]
    states = np.empty((x0.size, len(t_eval)))
    x_start = x0
    for a, b, u_fn in pieces:
        sel = (rel >= a) & (rel <= b) if a == 0.0 else (rel > a) & (rel <= b)
        ts = t_eval[sel] if a == 0.0 else np.concatenate([[t0 + a], t_eval[sel]])
        sol = solve_ivp(rhs_with(u_fn), (t0 + a, t0 + b), x_start, method=plant.method, t_eval=ts,
                        rtol=plant.rtol, atol=plant.atol, max_step=max_step)
        if not sol.success:
            raise FmuError("solve_ivp", "error", k, plant.log + [sol.message])
        states[:, sel] = sol.y if a == 0.0 else sol.y[:, 1:]
        x_start = sol.y[:, -1]
    y_all = np.empty(len(t_eval))
    for i, t in enumerate(t_eval):
        set_point(t, states[:, i])
        plant.get_y()
        y_all[i] = plant.y_buf[0]
    set_point(t_eval[-1], states[:, -1])   # leave the FMU at the period end
    if plant.needs_completed_step:
        f.completedIntegratorStep()
    grid_idx = np.searchsorted(rel, np.arange(L + 1) * tau)
    y_extra = None
    if extra_times is not None:
        y_extra = y_all[np.searchsorted(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))]
    u_grid = u.input_at(np.arange(L + 1) * tau)
    return PeriodTrace(y=y_all[grid_idx], u=u_grid, y_extra=y_extra)
