"""One period of a Co-Simulation FMU: each communication step sets u(iτ) and — for an FOH DAC — the first
input derivative (FMI 2.0 ``fmi2SetRealInputDerivatives``), then ``doStep(t_i, τ)``, with t_i = (kL + i)τ
from integer counters.  FMI 3.0 CS has no input derivatives, so only a ZOH DAC drives it exactly.

A period whose outputs all lie on the grid runs in one C call (``cosim.plant.native``, the same calls in
the same order); one that must stop inside a step (identification times off the grid), or an FMU
without the C stepper, runs here with the pre-bound ctypes calls of ``FmuPlant._bind_fast_calls``.
FMI failures surface through ``FmuPlant.advance``'s guard, or as ``FmuError`` from the C loop."""
from __future__ import annotations

import numpy as np

from .errors import FmuError, FmuSetupError, status_name
from .interface import DacOutput, PeriodTrace
from .native import StepFailure


def advance_cs(plant, k: int, u: DacOutput, extra_times) -> PeriodTrace:
    """Co-Simulation: period k as L communication steps of τ = T/L; outputs at the L+1 points (and at
    ``extra_times`` relative to the period start, splitting steps if the FMU can vary its step)."""
    L, tau = u.dac.steps_per_period, u.dac.step
    foh = u.dac.kind == "foh"
    u_right, u_left = u.knot_limits()
    splits: dict[int, list[tuple[float, int]]] = {}
    on_grid: list[tuple[int, int]] = []
    if extra_times is not None:
        for j, t in enumerate(np.asarray(extra_times, dtype=float)):
            i_near = int(round(t / tau))
            if abs(t - i_near * tau) <= 1e-9 * tau:
                on_grid.append((j, min(max(i_near, 0), L)))
            elif not plant.variable_step:
                raise FmuSetupError(
                    f"the Co-Simulation FMU {plant.md.modelName!r} cannot vary its communication step, so y is "
                    f"only seen on the grid iτ (τ = T/{L}); t = {t:.6g} is off it. Choose sim.steps_per_period "
                    "so the controller's sample grid lies on the communication grid (a multiple of N for "
                    "basis.grid = 'open', of N − 1 for 'closed'), or use plant.interface = 'me'")
            else:
                splits.setdefault(int(np.floor(t / tau)), []).append((t - np.floor(t / tau) * tau, j))
    y_extra = np.empty(0 if extra_times is None else len(extra_times))
    if not splits and plant.stepper is not None:     # the whole period in one C call
        try:
            y = plant.stepper.period(k, L, tau, u.values, u.slopes, foh)
        except StepFailure as e:
            raise FmuError(e.function, status_name(e.status), k, plant.log,
                           hint=f"at communication step {e.step} of {L} (t = {(k * L + e.step) * tau:.6g})") from None
        for j, i in on_grid:
            y_extra[j] = y[i]
        return PeriodTrace(y=y, u=u_right, u_left=u_left, y_extra=None if extra_times is None else y_extra)
    y = np.empty(L + 1)
    ub, yb = plant.u_buf, plant.y_buf
    values, slopes = u.values.tolist(), u.slopes.tolist()
    base = k * L
    for i in range(L):
        ub[0] = values[i]
        plant.set_u()
        if foh:
            plant.du_buf[0] = slopes[i]
            plant.set_du()
        if i == 0:
            plant.get_y()
            y[0] = yb[0]
        t_i = (base + i) * tau
        if i in splits:  # identification only: stop inside the step at the requested times
            done = 0.0
            for delta, j in sorted(splits[i]):
                plant.do_step(t_i + done, delta - done)
                plant.get_y()
                y_extra[j] = yb[0]
                ub[0] = values[i] + slopes[i] * delta
                plant.set_u()
                if foh:
                    plant.set_du()
                done = delta
            plant.do_step(t_i + done, tau - done)
        else:
            plant.do_step(t_i, tau)
        plant.get_y()
        y[i + 1] = yb[0]
    for j, i in on_grid:
        y_extra[j] = y[i]
    return PeriodTrace(y=y, u=u_right, u_left=u_left, y_extra=None if extra_times is None else y_extra)
