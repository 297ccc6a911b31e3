"""One period of a Model Exchange FMU: the project is the master and integrates ẋ = f(x, u(t)) itself.

The master loop is the standard one of the FMI standard (FMI 2.0 §3.2.3, FMI 3.0 §3.2.1; fmpy's
``simulate_fmu`` runs the same loop), with CVODE (``cosim.plant.cvode``) as the integrator:

* **no step crosses a kink of u**: a hold DAC (ZOH, FOH) is integrated knot interval by knot interval,
  each with the interval's own u(t) = u_i + u̇_i (t − iτ), and the integrator restarts at every knot (a
  multistep method's history does not carry over a jump of u or u̇); the ideal DAC is smooth, and is
  split only at the switch to θ̂[k] when θ̂[k] arrives inside the period;
* **state events**: the FMU's event indicators z(t) are root functions of the integration, so a sign
  change is located in time, the FMU's event iteration runs there (``fmi2EnterEventMode`` and
  ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` until converged) and the integration restarts
  from the — possibly re-initialised — states;
* **time events**: the next event time the FMU announces is a stop of the integration;
* **input events**: where u jumps (a ZOH knot, the switch to θ̂[k], a new period), the indicators are
  compared before and after the jump and an event iteration runs if one changed sign (a limiter on
  u engages at once, not one integration step late);
* **step events**: ``completedIntegratorStep`` is called at every stop and its request honoured.

**Exponential knot steps** (``plant.solver = 'auto'``, the default): for a hold DAC and an FMU without event
indicators, each knot interval is first one checked exponential Rosenbrock–Euler step (``me_exponential``):
exact for a linear model, two evaluations per knot instead of a CVODE restart's ≈ 20–100, so no step crosses a
kink of u either.  A step that fails its error test twice hands the interval, the rest of the period and a
back-off of periods to the CVODE loop above.

Outputs are read at the communication points iτ (left limits: the input of the interval that ends
there) and at ``extra_times``.  Each event is counted in ``MeMaster.events``.

CVODE evaluates the right-hand side and the indicators in C (``cosim.plant.native.me``: the FMU's own
functions, the interval's u(t) in a struct) — the same FMI calls in the same order as the Python
callbacks ``_rhs`` / ``_roots``, which remain the fallback (no compiler, a missing export,
``plant.stepping = 'python'``); ``MeMaster.stepping`` says which ran and why.  With a hold DAC the two
give the same periods to the bit.  A knot restart tries first the step the previous interval tried
first (``Cvode.restart``: no initial-step estimate); a period start or an event lets CVODE estimate.
"""
from __future__ import annotations

import ctypes

import numpy as np

from .cvode import DISCARD, Cvode, CvodeError
from .me_exponential import KnotExponential
from .errors import FmuError
from .interface import DacOutput, PeriodTrace
from .native.me import fourier_of, me_kernel

#: event iterations at one instant, and events in one knot interval, before the model counts as chattering
MAX_ITERATIONS, MAX_EVENTS_PER_INTERVAL = 100, 10_000


class MeMaster:
    """The Model Exchange master of one FMU instance: integrator, event indicators, the next time event.
    ``stepping``: 'auto' evaluates CVODE's callbacks in C when it can, 'python' never (``self.stepping``
    says which and why, as ``FmuPlant.stepping``)."""

    def __init__(self, plant, stepping: str = "auto"):
        f, c = plant.fmu, plant.fmu.component
        self.plant, self.f, self.c = plant, f, c
        self.fmi3 = plant.fmi3
        self.n = n = int(f.getNumberOfContinuousStates() if plant.fmi3 else plant.md.numberOfContinuousStates)
        self.nz = nz = int(f.getNumberOfEventIndicators() if plant.fmi3 else plant.md.numberOfEventIndicators or 0)
        self.set_time = f.fmi3SetTime if plant.fmi3 else f.fmi2SetTime
        self.set_x = f.fmi3SetContinuousStates if plant.fmi3 else f.fmi2SetContinuousStates
        self.get_x = f.fmi3GetContinuousStates if plant.fmi3 else f.fmi2GetContinuousStates
        self.get_dx = f.fmi3GetContinuousStateDerivatives if plant.fmi3 else f.fmi2GetDerivatives
        self.get_z = f.fmi3GetEventIndicators if plant.fmi3 else f.fmi2GetEventIndicators
        self.z = (ctypes.c_double * max(nz, 1))()
        self.x_buf = (ctypes.c_double * max(n, 1))()
        self.next_event: float | None = None
        self.z_signs: np.ndarray | None = None     # signs at the last stop; None: unknown (reset, states set)
        # the master changed the FMU's states (reset, set states) since its last integration: before anything
        # is read, the event iteration the FMI standard prescribes (its discrete states may not fit the new x)
        self.changed = True
        self.events = {"initial": 0, "state": 0, "time": 0, "input": 0, "step": 0}
        # the right-hand side and indicators in C (cosim.plant.native.me) or, as the fallback, Python callbacks
        self.kernel, self.stepping = me_kernel(plant, n, nz, stepping)
        self.cvode = Cvode(n, nz, self._rhs, self._roots if nz else None, plant.rtol, plant.atol,
                           plant.max_steps, "adams" if plant.solver == "adams" else "bdf", native=self.kernel)
        # a hold DAC's knot intervals by exponential steps (cosim.plant.me_exponential): with plant.solver =
        # 'auto', the C kernel, continuous states and no event indicators (their roots need CVODE)
        self.exponential = None
        if plant.solver == "auto" and self.kernel is not None and n and not nz:
            self.exponential = KnotExponential(self)
        # the input of the interval being integrated: u(t) = value + slope (t − start), or a smooth function
        self.value, self.slope, self.start, self.smooth = 0.0, 0.0, 0.0, None

    # -- what CVODE calls -------------------------------------------------------------------------
    def _u(self, t: float) -> float:
        return self.smooth(t) if self.smooth is not None else self.value + self.slope * (t - self.start)

    def _point(self, t: float, x_ptr) -> None:
        self.set_time(self.c, t)
        if self.n:
            self.set_x(self.c, x_ptr, self.n)
        self.plant.u_buf[0] = self._u(t)
        self.plant.set_u()

    def _rhs(self, t, x_ptr, dx_ptr):
        self._point(t, x_ptr)
        self.get_dx(self.c, dx_ptr, self.n)

    def _roots(self, t, x_ptr, z_ptr):
        self._point(t, x_ptr)
        self.get_z(self.c, z_ptr, self.nz)

    # -- the master's own steps -------------------------------------------------------------------
    def at(self, t: float) -> None:
        """Put the FMU at (t, x(t), u(t)) of the integration."""
        if self.kernel is not None:
            self.kernel.at(t, self.cvode.y)
        else:
            self._point(t, self.cvode.x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))

    def signs(self) -> np.ndarray:
        self.get_z(self.c, self.z, self.nz)
        return np.signbit(np.frombuffer(self.z, dtype=float, count=self.nz))

    def step_terminated(self, t: float) -> FmuError:
        """The error of an FMU whose completedIntegratorStep asked to end the simulation at t (the one message of
        every path that calls it: CVODE's steps, the exponential steps in Python and in C)."""
        return FmuError("completedIntegratorStep", "terminateSimulation", self.plant.k, self.plant.log,
                        hint=f"the FMU asked to end the simulation at t = {t:.6g} after an integrator step (an "
                             "assertion or a terminal condition of the model)")

    def event_update(self, t: float, kind: str, enter: bool = True) -> None:
        """The event iteration at t (FMI: Event Mode until the discrete states converge), then a new
        integration from the FMU's states; the FMU must be at (t, x, u) already."""
        f = self.f
        if enter:
            f.enterEventMode()
        for _ in range(MAX_ITERATIONS):
            info = f.updateDiscreteStates() if self.fmi3 else f.newDiscreteStates()
            needed, terminate, _, _, next_defined, next_time = info
            if terminate:
                raise FmuError("fmi3UpdateDiscreteStates" if self.fmi3 else "fmi2NewDiscreteStates",
                               "terminateSimulation", self.plant.k, self.plant.log,
                               hint=f"the FMU asked to end the simulation at t = {t:.6g} (an assertion or a "
                                    "terminal condition of the model)")
            if not needed:
                break
        else:
            raise FmuError("fmi3UpdateDiscreteStates" if self.fmi3 else "fmi2NewDiscreteStates",
                           "not converged", self.plant.k, self.plant.log,
                           hint=f"the event iteration at t = {t:.6g} did not converge in {MAX_ITERATIONS} rounds")
        self.next_event = float(next_time) if next_defined else None
        f.enterContinuousTimeMode()
        self.events[kind] += 1
        self.restart(t)

    def restart(self, t: float, keep_step: bool = False) -> None:
        """A new integration from the FMU's current states at t (``keep_step``: see ``Cvode.restart``)."""
        if self.n:
            self.get_x(self.c, self.x_buf, self.n)
        self.cvode.restart(t, np.frombuffer(self.x_buf, dtype=float, count=self.n) if self.n else None,
                           keep_step)
        if self.nz:
            self.z_signs = self.signs()

    def set_input(self, value: float = 0.0, slope: float = 0.0, start: float = 0.0, smooth=None,
                  fourier=None) -> None:
        """The interval's u(t): value + slope (t − start), or the ideal DAC's ``smooth(t)`` (Python) with its
        ``fourier`` terms (C, ``native.me.fourier_of``) about ``start``."""
        self.value, self.slope, self.start, self.smooth = value, slope, start, smooth
        if self.kernel is not None:
            if smooth is None:
                self.kernel.hold(value, slope, start)
            else:
                self.kernel.fourier(fourier, start)

    def jump(self, t: float, restart: bool) -> None:
        """The input was just changed at t: an input event if an indicator changed sign, else (for a jump of
        u or its slope) a new integration; ``z_signs`` None (after a reset) always iterates.  Without
        indicators there is nothing to compare, and the FMU's states are the integrator's (set at the last
        stop, or read after an event), so a restart needs no FMI call."""
        if restart and not self.nz:
            self.cvode.restart(t, keep_step=True)
            return
        self.at(t)
        if self.nz and (self.z_signs is None or np.any(self.signs() != self.z_signs)):
            self.event_update(t, "input")
        elif restart:
            self.restart(t, keep_step=True)

    def integrate(self, t: float, b: float, outputs: list[float], record) -> float:
        """From t to the interval end b, reading y at ``outputs`` (absolute times in (t, b]); returns b."""
        out = iter(outputs)
        target = next(out, None)
        events = 0
        tol = 1e-12 * max(1.0, abs(b))
        while t < b - tol:
            if self.next_event is not None and self.next_event <= t + tol:    # a time event due now
                self.at(t)
                kind = "time"
            else:
                stop = b if self.next_event is None or self.next_event >= b - tol else self.next_event
                t, crossed = self.cvode.advance(min(target if target is not None else b, stop), stop)
                step_event = terminate = False
                if self.kernel is not None:      # the same calls in C: at(t), y, completedIntegratorStep
                    y, step_event, terminate = self.kernel.stop(t, self.cvode.y,
                                                                target is not None and abs(t - target) <= tol)
                else:
                    self.at(t)
                    y = None
                while target is not None and abs(t - target) <= tol:   # (several times may round to one t)
                    record(target, y)
                    target = next(out, None)
                if self.kernel is None and self.plant.needs_completed_step:
                    step_event, terminate = self.f.completedIntegratorStep()
                if terminate:
                    raise self.step_terminated(t)
                kind = ("state" if crossed is not None else
                        "time" if self.next_event is not None and t >= self.next_event - tol else
                        "step" if step_event else None)
            if kind is None:
                continue
            self.event_update(t, kind)
            events += 1
            if events > MAX_EVENTS_PER_INTERVAL:
                raise FmuError("fmi2GetEventIndicators", "chattering", self.plant.k, self.plant.log,
                               hint=f"more than {MAX_EVENTS_PER_INTERVAL} events in one knot interval up to "
                                    f"t = {t:.6g}: the model switches without end (chattering)")
        while target is not None:      # outputs within the tolerance of b, after b was reached
            record(target)
            target = next(out, None)
        if self.nz:
            self.z_signs = self.signs()
        return b


def _exponential_pieces(me: "MeMaster", expo, pieces, t0: float, times: list[float], record, values=None,
                        slopes=None, tau: float = 0.0) -> tuple[int, int]:
    """The period's knot intervals by ``me_exponential`` steps while they pass its check; (the first piece left
    to CVODE, the index of its first output time) — (len(pieces), len(times)) when every step passed.  On a
    handover CVODE's state is the x the steps reached (``me.cvode.x``).  ``values``/``slopes``: the hold
    program, for the C batches of knots when no output lies between knots."""
    x = me.cvode.x[: expo.n].copy()
    f0, u_prev = None, None
    j = 1
    completed = me.plant.needs_completed_step
    knots_only = values is not None and len(times) == len(pieces) + 1     # no output between knots: C batches
    i = 0
    while i < len(pieces):
        if knots_only and expo.J is not None:     # as many knots as pass, in one C call (the same steps)
            k, why, x, f0, u_prev, ys = expo.knots(i, len(pieces) - i, t0, tau, values, slopes, x, f0, u_prev,
                                                   completed)
            for offset, y in enumerate(ys):
                record(times[j + offset], float(y))
            i, j = i + k, j + k
            if why == 3:
                raise me.step_terminated(t0 + pieces[i - 1][1])
            if why == 2:
                me.event_update(t0 + pieces[i - 1][1], "step")
                x, f0 = me.cvode.x[: expo.n].copy(), None
            if why != 1:
                continue                  # all done, or after the event: on from the next knot
            expo.J = None                 # rejected with the kept J: the one retry below takes J here
        a, b, inp = pieces[i]
        t, h = t0 + a, b - a
        v, s = inp["value"], inp["slope"]
        done = None
        try:
            if f0 is None or u_prev is None or abs(v - u_prev) > 4 * np.finfo(float).eps * max(abs(v), 1.0):
                f0 = expo.f(t, x, v)      # a ZOH jump (or the first knot): f at the new input
            fresh = expo.J is None
            if fresh:
                expo.jacobian(t, x, v)
            done = expo.step(t, h, x, v, s, f0, completed)
            if done is None and not fresh:    # once more from J and b at this point, then CVODE
                expo.jacobian(t, x, v)
                done = expo.step(t, h, x, v, s, f0, completed)
        except Exception as err:  # noqa: BLE001 - fmpy's FMICallException: a discard hands the interval to CVODE
            if getattr(err, "status", None) != DISCARD:
                raise
            expo.kernel.d.status = 0
            expo.J = None
        stop_j = j
        end = t0 + b
        while stop_j < len(times) and times[stop_j] <= end + 1e-12 * max(1.0, abs(end)):
            stop_j += 1
        if done is None:
            expo.failed()
            me.cvode.x[: expo.n] = x
            me.at(t)                      # the FMU back at (t, x, u) for CVODE
            return i, j
        inside = [tt for tt in times[j:stop_j] if tt < end - 1e-12 * max(1.0, abs(end))]
        x_end, f_end, y_end = done
        if inside:
            for tt, y in zip(inside, expo.at_offsets(t, x, v, s, f0, [tt - t for tt in inside])):
                record(tt, y)
            expo.f(end, x_end, v + s * h, want_y=True)     # the FMU back at the step's end
        for tt in times[j + len(inside):stop_j]:
            record(tt, y_end)
        j = stop_j
        x, f0, u_prev = x_end, f_end, v + s * h
        d = expo.kernel.d
        if d.terminate:
            raise me.step_terminated(end)
        if d.enter:                       # the FMU asked for an event iteration at this step's end
            me.event_update(end, "step")
            x, f0 = me.cvode.x[: expo.n].copy(), None
        i += 1
    me.cvode.x[: expo.n] = x
    return len(pieces), len(times)


def advance_me(plant, k: int, u: DacOutput, extra_times) -> PeriodTrace:
    """Model Exchange: period k by the master loop above; y at the L+1 communication points (and at
    ``extra_times`` ∈ [0, T] relative to the period start)."""
    me: MeMaster = plant.me
    dac = u.dac
    L, tau, T = dac.steps_per_period, dac.step, dac.basis.period
    t0 = k * T
    rel = np.arange(L + 1) * tau
    if extra_times is not None:
        rel = np.union1d(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))
    times = (t0 + rel).tolist()       # distinct relative times can round to one absolute time
    y_at: dict[float, float] = {}

    def record(t: float, y: float | None = None) -> None:      # y: read at t already (MeKernel.stop)
        if y is None:
            plant.get_y()
            y = plant.y_buf[0]
        y_at[t] = y

    # the intervals with their own u(t): knot intervals for a hold DAC, around the switch for the ideal one
    if dac.kind == "ideal":     # θ̂[k] from the switch on (switch = 0: all period, L: none of it)
        post = dac.evaluator(u.theta_real), fourier_of(dac, u.theta_real)
        pre = (dac.evaluator(u.pre_real), fourier_of(dac, u.pre_real)) if u.switch > 0 else post
        if 0 < u.switch < L:
            pieces = [(0.0, u.switch_time, dict(smooth=lambda t: pre[0](t - t0), fourier=pre[1], start=t0)),
                      (u.switch_time, T, dict(smooth=lambda t: post[0](t - t0), fourier=post[1], start=t0))]
        else:
            whole = pre if u.switch >= L else post
            pieces = [(0.0, T, dict(smooth=lambda t: whole[0](t - t0), fourier=whole[1], start=t0))]
    else:
        values, slopes = u.values.tolist(), u.slopes.tolist()
        pieces = [(i * tau, (i + 1) * tau, dict(value=values[i], slope=slopes[i], start=t0 + i * tau))
                  for i in range(L)]
        pieces[-1] = (pieces[-1][0], T, pieces[-1][2])      # the period ends at T exactly
    try:
        me.set_input(**pieces[0][2])
        changed = me.changed
        me.restart(t0)                    # the states may have been set since the last period
        if changed:                       # set by the master: the FMU's modes follow the new x first
            me.at(t0)
            me.event_update(t0, "initial")
            me.changed = False
        else:
            me.jump(t0, restart=False)
        record(times[0])
        first, j = 0, 1
        expo = me.exponential
        if (expo is not None and dac.kind != "ideal" and (me.next_event is None or me.next_event > t0 + T)
                and expo.begin_period()):
            first, j = _exponential_pieces(me, expo, pieces, t0, times, record,
                                           np.ascontiguousarray(u.values, dtype=float),
                                           np.ascontiguousarray(u.slopes, dtype=float), tau)
        for i, (a, b, inp) in enumerate(pieces[first:], start=first):
            if i or expo is not None:     # (at i = 0 the exponential steps may have used the kernel's input)
                me.set_input(**inp)
                if i:                     # a new interval, or the handover: CVODE from x at t0 + a
                    me.jump(t0 + a, restart=True)
            end = t0 + b
            stop_j = j
            while stop_j < len(times) and times[stop_j] <= end + 1e-12 * max(1.0, abs(end)):
                stop_j += 1
            me.integrate(t0 + a, end, times[j:stop_j], record)
            j = stop_j
    except CvodeError as e:
        raise FmuError("CVode", "error", k, [*plant.log, str(e)],
                       hint="the Model Exchange integration failed; try plant.rtol/plant.atol, or check the "
                            "model's free response (cosim probe --identify)") from None
    y_all = np.array([y_at[t] for t in times])
    grid_idx = np.searchsorted(rel, np.arange(L + 1) * tau)
    y_extra = None
    if extra_times is not None:
        y_extra = y_all[np.searchsorted(rel, np.clip(np.asarray(extra_times, dtype=float), 0.0, T))]
    u_right, u_left = u.knot_limits()
    return PeriodTrace(y=y_all[grid_idx], u=u_right, u_left=u_left, y_extra=y_extra)
