"""The plant P as an FMU stepped by fmpy (FMI 2.0 / 3.0, Co-Simulation or Model Exchange).

Per period k the plant node receives the DAC output (``DacOutput``) and returns the output y and
the applied input u on the communication grid t = kT + iτ, i = 0..L (τ = T/L; times from integer
counters), and the sensor reads x[k+1] = x((k+1)T) from the FMU's continuous states.

* Co-Simulation: each communication step sets u(iτ) and — for an FOH DAC — the first input
  derivative (FMI 2.0 ``fmi2SetRealInputDerivatives``), then ``doStep(t_i, τ)``.  FMI 3.0 CS has no
  input derivatives, so only a ZOH DAC can drive it exactly.
* Model Exchange: the project integrates ẋ = f(x, u(t)) itself with scipy's ``solve_ivp`` and
  evaluates u(t) from the DAC at the solver's own times, so any DAC kind (including ``ideal``)
  is fed exactly as configured.

Every FMI call goes through ``_FmuCalls.call``, which checks the status and, on failure, raises
``FmuError`` naming the function, the status, the period and the FMU's own log lines.
"""
from __future__ import annotations

import ctypes
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .dac import Dac

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


class FmuError(RuntimeError):
    """An FMU call failed; carries the FMI function, status, period and the FMU's log lines."""

    def __init__(self, function: str, status: str, k: int | None, log: list[str], hint: str = ""):
        self.function, self.status, self.k, self.log = function, status, k, list(log)
        where = f" at period k={k}" if k is not None else ""
        lines = "".join(f"\n  FMU log: {line}" for line in self.log[-10:]) or "\n  (the FMU logged nothing)"
        super().__init__(f"{function} returned {status}{where}{lines}" + (f"\n  hint: {hint}" if hint else ""))


@dataclass
class DacOutput:
    """What the DAC hands the plant for one period: θ̂ (real coordinates) and the step program."""

    theta_real: np.ndarray
    values: np.ndarray   # u(iτ), i = 0..L−1
    slopes: np.ndarray   # du/dt on each step (0 for ZOH)
    dac: Dac


@dataclass
class PeriodTrace:
    """y and u on the communication grid of one period, i = 0..L (u at i = L is the left limit)."""

    y: np.ndarray
    u: np.ndarray


def _resolve(md, name: str, what: str):
    names = {v.name: v for v in md.modelVariables}
    if name in names:
        return names[name]
    import difflib
    close = difflib.get_close_matches(name, list(names), n=5)
    raise ValueError(f"{what} {name!r} is not a variable of the FMU {md.modelName!r}; "
                     f"closest matches: {close or 'none'}")


class FmuPlant:
    """An FMU plant with input ``input_name``, output ``output_name`` and its continuous states."""

    def __init__(self, path: str | Path, dac: Dac, interface: str = "cs", input_name: str = "u",
                 output_name: str = "y", parameters: dict[str, float] | None = None,
                 rtol: float = 1e-10, atol: float = 1e-12):
        import fmpy
        from fmpy import read_model_description

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"plant.fmu: no FMU file at {self.path}")
        self.md = md = read_model_description(str(self.path))
        self.dac = dac
        self.interface = interface
        self.fmi3 = md.fmiVersion.startswith("3")
        self.rtol, self.atol = rtol, atol
        kind = md.coSimulation if interface == "cs" else md.modelExchange
        if kind is None:
            offered = [n for n, k in (("cs", md.coSimulation), ("me", md.modelExchange)) if k]
            raise ValueError(f"plant.interface={interface!r}: the FMU offers only {offered}")
        if interface == "cs" and dac.kind == "ideal":
            raise ValueError("dac.kind='ideal' cannot drive a Co-Simulation FMU (it sees one value per "
                             "step); use dac.kind='foh' or 'zoh', or plant.interface='me'")
        if interface == "cs" and dac.kind == "foh" and not (not self.fmi3 and kind.canInterpolateInputs):
            raise ValueError("dac.kind='foh' needs input derivatives (FMI 2.0 canInterpolateInputs), which "
                             f"this {md.fmiVersion} FMU does not offer; use dac.kind='zoh'")
        self.u_var = _resolve(md, input_name, "plant.input")
        self.y_var = _resolve(md, output_name, "plant.output")
        self.states = [d.variable.derivative for d in md.derivatives]
        if not self.states:
            raise ValueError(f"the FMU {md.modelName!r} declares no continuous states (ModelStructure/"
                             "Derivatives), so the sensor cannot read x[k]")
        self.n_states = len(self.states)
        self.log: list[str] = []
        self.k: int | None = None
        self._unzip = tempfile.mkdtemp(prefix="cosim-fmu-")
        fmpy.extract(str(self.path), self._unzip)
        self._instantiate(kind.modelIdentifier, parameters or {})

    # -- the one place every FMI call goes through ------------------------------------------------
    def call(self, function: str, *args):
        from fmpy.fmi1 import FMICallException
        try:
            return getattr(self.fmu, function)(*args)
        except FMICallException as e:
            status = STATUS[e.status] if e.status < len(STATUS) else str(e.status)
            raise FmuError(e.function, status, self.k, self.log) from None

    def _logger(self, *args):
        # FMI 2.0 (component, instanceName, status, category, message) | FMI 3.0 (env, status, category, message)
        status, category, message = args[-3:]
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        self.log.append(f"[{STATUS[status] if status < len(STATUS) else status}] {text}")

    def _instantiate(self, model_identifier: str, parameters: dict[str, float]):
        md = self.md
        common = dict(unzipDirectory=self._unzip, modelIdentifier=model_identifier, instanceName="plant")
        if self.fmi3:
            from fmpy.fmi3 import FMU3Model, FMU3Slave
            self.fmu = (FMU3Slave if self.interface == "cs" else FMU3Model)(
                guid=md.instantiationToken, **common)
            self.fmu.instantiate(logMessage=self._logger)
            self._set, self._get = self.fmu.setFloat64, self.fmu.getFloat64
            self.call("enterInitializationMode", None, 0.0)
        else:
            from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
                fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
            from fmpy import calloc, free
            from fmpy.logging import addLoggerProxy
            self.fmu = (FMU2Slave if self.interface == "cs" else FMU2Model)(guid=md.guid, **common)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._logger)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(ctypes.byref(cb))
            self._callbacks = cb  # keep alive
            self.fmu.instantiate(callbacks=cb, loggingOn=True)
            self._set, self._get = self.fmu.setReal, self.fmu.getReal
            self.call("setupExperiment", None, 0.0)
            self.call("enterInitializationMode")
        for name, value in parameters.items():
            var = _resolve(md, name, "plant.parameters")
            self._checked(self._set, f"set {name}", [var.valueReference], [float(value)])
        self.call("exitInitializationMode")
        if self.interface == "me":
            if self.fmi3:
                self.call("enterContinuousTimeMode")
            else:
                self.call("enterContinuousTimeMode")
        self._vr_u = [self.u_var.valueReference]
        self._vr_y = [self.y_var.valueReference]
        self._vr_x = [s.valueReference for s in self.states]
        self._bind_fast_calls()

    def _checked(self, fn, label: str, *args):
        from fmpy.fmi1 import FMICallException
        try:
            return fn(*args)
        except FMICallException as e:
            status = STATUS[e.status] if e.status < len(STATUS) else str(e.status)
            raise FmuError(e.function, status, self.k, self.log, hint=label) from None

    def _bind_fast_calls(self):
        """Pre-built ctypes arguments: the per-step calls then cost one foreign call each."""
        f, c = self.fmu, self.fmu.component
        self._u_buf = (ctypes.c_double * 1)()
        self._y_buf = (ctypes.c_double * 1)()
        vr_u = (ctypes.c_uint32 * 1)(self.u_var.valueReference)
        vr_y = (ctypes.c_uint32 * 1)(self.y_var.valueReference)
        if self.fmi3:
            self._set_u = lambda: f.fmi3SetFloat64(c, vr_u, 1, self._u_buf, 1)
            self._get_y = lambda: f.fmi3GetFloat64(c, vr_y, 1, self._y_buf, 1)
            if self.interface == "cs":
                flags = [ctypes.c_bool() for _ in range(3)]
                last = ctypes.c_double()
                self._do_step = lambda t, h: f.fmi3DoStep(c, t, h, True, ctypes.byref(flags[0]),
                                                          ctypes.byref(flags[1]), ctypes.byref(flags[2]),
                                                          ctypes.byref(last))
        else:
            self._set_u = lambda: f.fmi2SetReal(c, vr_u, 1, self._u_buf)
            self._get_y = lambda: f.fmi2GetReal(c, vr_y, 1, self._y_buf)
            if self.interface == "cs":
                order = (ctypes.c_int * 1)(1)
                self._du_buf = (ctypes.c_double * 1)()
                self._set_du = lambda: f.fmi2SetRealInputDerivatives(c, vr_u, 1, order, self._du_buf)
                self._do_step = lambda t, h: f.fmi2DoStep(c, t, h, True)

    # -- the plant node ---------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """Sensor S: x[k] read from the FMU's continuous states."""
        return np.array(self._checked(self._get, "read the states", self._vr_x))

    def advance(self, k: int, u: DacOutput) -> PeriodTrace:
        """Run period k under the DAC output; returns y, u on the L+1 communication points."""
        self.k = k
        try:
            return self._advance_cs(k, u) if self.interface == "cs" else self._advance_me(k, u)
        except FmuError:
            raise
        except Exception as e:  # fmpy raises FMICallException from the fast calls
            from fmpy.fmi1 import FMICallException
            if isinstance(e, FMICallException):
                status = STATUS[e.status] if e.status < len(STATUS) else str(e.status)
                raise FmuError(e.function, status, k, self.log) from None
            raise

    def _advance_cs(self, k: int, u: DacOutput) -> PeriodTrace:
        L, tau = u.dac.steps_per_period, u.dac.step
        y = np.empty(L + 1)
        ub, yb = self._u_buf, self._y_buf
        foh = u.dac.kind == "foh"
        values, slopes = u.values.tolist(), u.slopes.tolist()
        base = k * L
        for i in range(L):
            ub[0] = values[i]
            self._set_u()
            if foh:
                self._du_buf[0] = slopes[i]
                self._set_du()
            if i == 0:
                self._get_y()
                y[0] = yb[0]
            self._do_step((base + i) * tau, tau)
            self._get_y()
            y[i + 1] = yb[0]
        u_grid = np.append(u.values, u.values[-1] + u.slopes[-1] * tau)
        return PeriodTrace(y=y, u=u_grid)

    def _advance_me(self, k: int, u: DacOutput) -> PeriodTrace:
        from scipy.integrate import solve_ivp
        L, tau = u.dac.steps_per_period, u.dac.step
        T = u.dac.basis.period
        t0 = k * T
        n = self.n_states
        x_buf = (ctypes.c_double * n)()
        dx_buf = (ctypes.c_double * n)()
        f, c = self.fmu, self.fmu.component
        theta = u.theta_real
        dac = u.dac

        def set_point(t, x):
            self.call("setTime", t)
            x_buf[:] = list(x)
            if self.fmi3:
                f.fmi3SetContinuousStates(c, x_buf, n)
            else:
                f.fmi2SetContinuousStates(c, x_buf, n)
            # left limit at the period end: the DAC of period k only knows θ̂[k]
            self._u_buf[0] = float(dac.input_at(theta, np.array([min(t - t0, T)]))[0])
            self._set_u()

        def rhs(t, x):
            set_point(t, x)
            if self.fmi3:
                f.fmi3GetContinuousStateDerivatives(c, dx_buf, n)
            else:
                f.fmi2GetDerivatives(c, dx_buf, n)
            return np.frombuffer(dx_buf, dtype=float).copy()

        x0 = self.state()
        grid = t0 + np.arange(L + 1) * tau
        # Hold DACs have kinks at the knots: integrate knot to knot there; ideal is smooth.
        sol = solve_ivp(rhs, (grid[0], grid[-1]), x0, method="DOP853", t_eval=grid,
                        rtol=self.rtol, atol=self.atol,
                        max_step=tau if dac.kind != "ideal" else np.inf)
        if not sol.success:
            raise FmuError("solve_ivp", "error", k, self.log + [sol.message])
        y = np.empty(L + 1)
        for i, t in enumerate(grid):
            set_point(t, sol.y[:, i])
            self._get_y()
            y[i] = self._y_buf[0]
        u_grid = dac.input_at(theta, np.arange(L + 1) * tau)
        return PeriodTrace(y=y, u=u_grid)

    def close(self):
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001 - closing after a failure must not mask the failure
            pass
        shutil.rmtree(self._unzip, ignore_errors=True)
