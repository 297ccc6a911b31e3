"""The plant P as an FMU stepped by fmpy (FMI 2.0 / 3.0, Co-Simulation or Model Exchange).

Any FMU can be the plant: the project's own (``cosim.plant.build``) or one a modelling tool exported.
Input and output are chosen by name, parameters are set by name (arrays for FMI 3.0, structural
parameters in Configuration Mode), and the sensor reads x[k] from the continuous states that the
model description links to derivatives — or from the variables named in ``states``.

Per period k the plant node receives the DAC output (``DacOutput``) and returns the output y and
the applied input u on the communication grid t = kT + iτ, i = 0..L (τ = T/L; times from integer
counters); ``extra_times`` adds outputs at other times of the period (the identification uses it
for the controller's sample grid).

How a period is stepped: ``cosim.plant.fmu_cs`` (Co-Simulation) and ``cosim.plant.fmu_me`` (Model
Exchange, integrated by the project); the model description is read in ``cosim.plant.description``.

Every FMI call goes through fmpy's status check; ``FmuPlant._guard`` turns a failure into
``FmuError`` naming the FMI function, the status, the period and the FMU's own log lines (kept in
``FmuPlant.log`` from the FMU's logger callback).
"""
from __future__ import annotations

import atexit
import contextlib
import ctypes
import re
import shutil
import tempfile
import weakref
from collections import deque
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..model.dac import Dac
from .description import (REAL_TYPES, check_binary, discovered_states, read_description, resolve_variable,
                          variable_size)
from .errors import FmuError, FmuSetupError, status_name
from .fmu_cs import advance_cs
from .fmu_me import MeMaster, advance_me
from .interface import DacOutput, PeriodTrace

_LOG_KEEP = 2000
#: variabilities of variables that do not change during a run: no state, no output to control
_TIME_INVARIANT = ("constant", "fixed", "tunable")
#: log categories that trace every FMI call (OpenModelica's logFmi2Call)
_CALL_TRACE = re.compile(r"fmi\d?call|calls?$", re.IGNORECASE)


# -- the plant --------------------------------------------------------------------------------------
#: set once this process has loaded an FMU's binary (``cosim.entry.exit_after`` then skips Python's finalization)
NATIVE_LOADED = False
#: the plants not closed yet: closed at interpreter exit (their instance freed, their extraction removed), so a
#: program that never calls close() leaves no cosim-fmu-* directory behind
_OPEN: "weakref.WeakSet[FmuPlant]" = weakref.WeakSet()


@atexit.register
def _close_open_plants() -> None:
    for plant in list(_OPEN):
        try:
            plant.close()
        except Exception:  # noqa: BLE001 - at exit: the others still get closed
            pass


class FmuPlant:
    """An FMU plant with input ``input_name``, output ``output_name`` and state variables ``states``.

    ``parameters``: name → value (a list for an FMI 3.0 array; structural parameters go through
    Configuration Mode).  ``states``: names of the variables the sensor reads (default: the
    derivative-linked continuous states).  ``rtol``/``atol``/``max_steps``/``solver`` ('auto': checked
    exponential knot steps where the FMU allows, else CVODE's BDF; 'bdf' or 'adams': CVODE only): the Model
    Exchange integration (``cosim.plant.fmu_me``).  ``stepping``: 'auto' steps a
    Co-Simulation period, or evaluates the Model Exchange right-hand side, in C (``cosim.plant.native``)
    when it can, 'python' never; ``self.stepping`` says which and why.
    """

    def __init__(self, path: str | Path, dac: Dac, interface: str = "cs", input_name: str = "u",
                 output_name: str = "y", parameters: dict[str, Any] | None = None,
                 rtol: float = 1e-10, atol: float = 1e-12, states: list[str] | None = None,
                 max_steps: int = 100_000, solver: str = "auto", stepping: str = "auto"):
        import fmpy

        # every check that needs only the model description, in the order a user fixes them: the file,
        # the interface, the binary, input and output, parameters, states, and what the DAC needs
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"plant.fmu: no FMU file at {self.path}")
        self.md = md = read_description(self.path)
        self.dac = dac
        self.interface = interface
        self.fmi3 = md.fmiVersion.startswith("3")
        self.rtol, self.atol, self.max_steps, self.solver = rtol, atol, max_steps, solver
        self.solver_warnings: dict[str, int] = {}    # SUNDIALS' warnings by kind, over every integrator of this plant
        self.me_steps: dict[str, int] = {}           # the exponential knot steps' counts (cosim.plant.me_exponential)
        self._stepping_mode, self.stepper, self.stepping = stepping, None, "Model Exchange (CVODE)"
        self.kind = kind = md.coSimulation if interface == "cs" else md.modelExchange
        if kind is None:
            offered = [n for n, k in (("cs", md.coSimulation), ("me", md.modelExchange)) if k]
            raise FmuSetupError(f"plant.interface = {interface!r}: the FMU {md.modelName!r} offers only {offered}")
        check_binary(self.path, md)
        self.parameters = dict(parameters or {})
        self.u_var = self._io_variable(input_name, "plant.input", "input")
        self.y_var = self._io_variable(output_name, "plant.output", "output")
        self._param_vars = {n: self._parameter_variable(n, v) for n, v in self.parameters.items()}
        self.states_given = bool(states)
        if states:
            self.states = [resolve_variable(md, n, "plant.states") for n in states]
            bad = [v.name for v in self.states if v.type not in REAL_TYPES]
            if bad:
                raise FmuSetupError(f"plant.states: {bad} are not real variables")
            fixed = [v.name for v in self.states if v.variability in _TIME_INVARIANT
                     or v.causality in ("parameter", "calculatedParameter", "structuralParameter")]
            if fixed:
                raise FmuSetupError(f"plant.states: {fixed} do not change in time (parameters or constants); the "
                                    "state is what evolves: positions, velocities, integrator outputs "
                                    f"(the FMU's own: {', '.join(v.name for v in discovered_states(md)) or 'none'})")
        else:
            self.states = discovered_states(md)   # none: a static plant (y depends on u only), checked
        self.state_sizes = [variable_size(md, v, self.parameters) for v in self.states]   # by identify
        self.n_states = int(sum(self.state_sizes))
        self.input_derivatives = bool(interface == "cs" and not self.fmi3 and kind.canInterpolateInputs)
        if interface == "cs" and dac.kind == "ideal":
            raise FmuSetupError("dac.kind = 'ideal' cannot drive a Co-Simulation FMU (it sees one value per "
                                "step); use dac.kind = 'foh' or 'zoh', or plant.interface = 'me'")
        if interface == "cs" and dac.kind == "foh" and not self.input_derivatives:
            why = ("FMI 3.0 Co-Simulation has no input derivatives (FMI 2.0's fmi2SetRealInputDerivatives was "
                   "not carried over)" if self.fmi3 else
                   "this FMI 2.0 Co-Simulation FMU has canInterpolateInputs = false")
            raise FmuSetupError(f"dac.kind = 'foh' needs the input's slope on each step, and {why}; use "
                                "dac.kind = 'zoh'" + (" or plant.interface = 'me'" if md.modelExchange else ""))
        self.me_states_are_sensor = interface == "me" and [v.name for v in self.states] == \
            [v.name for v in discovered_states(md)]
        self.can_get_set_state = bool(kind.canGetAndSetFMUstate)
        self.variable_step = interface == "me" or bool(kind.canHandleVariableCommunicationStepSize)
        self.log: deque[str] = deque(maxlen=_LOG_KEEP)     # the FMU's last messages, for FmuError
        self.k: int | None = None
        self.fmu = None
        self._snapshot = None
        global NATIVE_LOADED
        NATIVE_LOADED = True
        self._unzip = tempfile.mkdtemp(prefix="cosim-fmu-")
        _OPEN.add(self)
        try:
            fmpy.extract(str(self.path), self._unzip)
        except Exception as e:  # noqa: BLE001 - zipfile/zlib raise BadZipFile, zlib.error, EOFError, OSError …
            shutil.rmtree(self._unzip, ignore_errors=True)
            raise FmuSetupError(f"plant.fmu = {str(self.path)!r}: the FMU archive cannot be extracted "
                                f"({type(e).__name__}: {e}); a member is corrupt or the file is truncated: "
                                "export the FMU again, or check the copy (e.g. `unzip -t`)") from None
        try:
            self._start()
        except (FmuError, FmuSetupError):
            self.close()
            raise
        except Exception as e:  # noqa: BLE001 - fmpy raises bare Exceptions for a library or instance it cannot make
            self.close()
            raise FmuError(f"fmi{3 if self.fmi3 else 2}Instantiate", "failed", None, self.log,
                           hint=f"{e}; the FMU's binary for this platform could not be loaded or instantiated "
                                "(check it with the tool that exported it, or fmpy's `fmpy validate`)") from None

    def _io_variable(self, name: str, key: str, causality: str):
        md = self.md
        real = [v.name for v in md.modelVariables if v.causality == causality and v.type in REAL_TYPES]
        if not real:
            raise FmuSetupError(f"the FMU {md.modelName!r} has no real {causality} variable (it has: "
                                f"{', '.join(v.name + ' ' + v.type for v in md.modelVariables if v.causality == causality) or 'none'}); "
                                f"the plant needs one real {causality}")
        try:
            var = resolve_variable(md, name, key)
        except FmuSetupError as e:
            raise FmuSetupError(f"{e}; real {causality}s: {', '.join(real)}") from None
        if var.type not in REAL_TYPES:
            raise FmuSetupError(f"{key} = {name!r} is a {var.type} variable; it must be real "
                                f"(real {causality}s: {', '.join(real)})")
        if causality == "input" and var.causality != "input":
            raise FmuSetupError(f"{key} = {name!r} has causality {var.causality!r}, not 'input' "
                                f"(inputs: {', '.join(real)})")
        if causality == "output" and (var.causality not in ("output", "local") or var.variability in _TIME_INVARIANT):
            raise FmuSetupError(f"{key} = {name!r} is a {var.variability or ''} {var.causality} variable: it "
                                f"does not follow the input, so there is nothing to control; choose an output "
                                f"({', '.join(real)})")
        size = variable_size(md, var, self.parameters)
        if size != 1:
            raise FmuSetupError(f"{key} = {name!r} is an FMI 3.0 array of {size} values; the plant's {causality} "
                                f"is one scalar (scalar real {causality}s: "
                                f"{', '.join(n for n in real if variable_size(md, resolve_variable(md, n, key)) == 1) or 'none'})")
        return var

    def _parameter_variable(self, name: str, value):
        """The variable ``plant.parameters.NAME`` sets: one that can be set before the run, with as many
        values as it has elements."""
        var = resolve_variable(self.md, name, f"plant.parameters.{name}")
        if var.causality in ("output", "calculatedParameter", "independent") or var.variability == "constant":
            raise FmuSetupError(f"plant.parameters.{name}: {name!r} is a {var.variability} {var.causality} "
                                "variable, which an FMU does not let anyone set; parameters are listed by "
                                f"cosim probe {self.path.name}")
        given = int(np.size(np.asarray(value, dtype=object)))
        size = variable_size(self.md, var, self.parameters)
        if given != size:
            raise FmuSetupError(f"plant.parameters.{name}: {given} value{'s' if given != 1 else ''} for "
                                f"{var.type}{f'[{size}]' if size != 1 else ''}; give {size} "
                                f"({'a list, row-major' if size != 1 else 'one number'})")
        return var

    # -- the one place FMI failures are translated ------------------------------------------------
    @contextlib.contextmanager
    def _guard(self, hint: str = "") -> Iterator[None]:
        from fmpy.fmi1 import FMICallException
        try:
            yield
        except FMICallException as e:
            raise self._fmu_error(e, hint) from None

    def _fmu_error(self, e, hint: str = "") -> FmuError:
        """The ``FmuError`` of fmpy's ``FMICallException`` ``e``: the FMI function, its status, the period, the log."""
        return FmuError(e.function, status_name(e.status), self.k, self.log, hint=hint)

    def call(self, function: str, *args):
        """One FMI call by fmpy's name (``doStep``, ``setReal``, ...), status checked."""
        with self._guard():
            return getattr(self.fmu, function)(*args)

    def _logger(self, *args):
        # FMI 2.0 (component, instanceName, status, category, message) | FMI 3.0 (env, status, category, message)
        status, category, message = args[-3:]
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category)
        self.log.append(f"[{status_name(status)}] {cat}: {text}")

    # -- life cycle -----------------------------------------------------------------------------
    def _start(self, initial_state: np.ndarray | None = None):
        """Instantiate, configure, set parameters (and start values of the states), initialise."""
        md, kind = self.md, self.kind
        common = dict(unzipDirectory=self._unzip, modelIdentifier=kind.modelIdentifier, instanceName="plant")
        structural = {n: v for n, v in self.parameters.items()
                      if self._param_vars[n].causality == "structuralParameter"}
        with self._guard("while instantiating and initialising the FMU"):
            if self.fmi3:
                from fmpy.fmi3 import FMU3Model, FMU3Slave
                self.fmu = (FMU3Slave if self.interface == "cs" else FMU3Model)(
                    guid=md.instantiationToken, **common)
                self.fmu.instantiate(loggingOn=True, logMessage=self._logger)
                self._quiet_call_trace()
                if structural:
                    self.fmu.enterConfigurationMode()
                    for name, value in structural.items():
                        self._set_by_name(name, value)
                    self.fmu.exitConfigurationMode()
                self.fmu.enterInitializationMode(startTime=0.0)
            else:
                from fmpy import calloc, free
                from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
                from fmpy.logging import addLoggerProxy
                self.fmu = (FMU2Slave if self.interface == "cs" else FMU2Model)(guid=md.guid, **common)
                cb = fmi2CallbackFunctions()
                cb.logger = fmi2CallbackLoggerTYPE(self._logger)
                cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
                cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
                addLoggerProxy(ctypes.byref(cb))
                self._callbacks = cb  # keep alive
                self.fmu.instantiate(callbacks=cb, loggingOn=True)
                self._quiet_call_trace()
                self.fmu.setupExperiment(startTime=0.0)
                self.fmu.enterInitializationMode()
            for name, value in self.parameters.items():
                if name not in structural:
                    self._set_by_name(name, value)
            if initial_state is not None:
                self._set_state_values(initial_state)
            self.fmu.exitInitializationMode()
            self._bind_fast_calls()
            if self.interface == "me":   # the FMU is in Event Mode: the initial event iteration
                self.me.event_update(0.0, "initial", enter=False)
                self._initial_next_event = self.me.next_event
        if self.can_get_set_state and initial_state is None:
            with self._guard("fmiGetFMUState"):
                self._snapshot = self.fmu.getFMUState() if self.fmi3 else self.fmu.getFMUstate()

    def _quiet_call_trace(self):
        """Every log category but the FMU's call tracing: OpenModelica's ``logFmi2Call`` (and ``logAll``, which
        includes it) sends each FMI call through the Python logger — 2.7× the cost of an ME period.  Only an
        FMU that declares such a category is changed (an FMU may log its errors under categories it does not
        declare, which any restriction would silence); a refusal leaves logging as it is."""
        from fmpy.fmi1 import FMICallException
        names = [c.name for c in self.md.logCategories]
        if not any(_CALL_TRACE.search(n) for n in names):
            return
        keep = [n for n in names if not _CALL_TRACE.search(n) and n.lower() != "logall"]
        try:
            self.fmu.setDebugLogging(True, keep)
        except FMICallException:
            pass

    def _set_by_name(self, name: str, value):
        var = self._param_vars.get(name) or resolve_variable(self.md, name, "variable")
        values = np.atleast_1d(np.asarray(value)).ravel().tolist()   # row-major (FMI 3.0 arrays)
        t = var.type
        if t in REAL_TYPES:
            setter, values = (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal), [float(v) for v in values]
        elif t == "Boolean":
            setter, values = self.fmu.setBoolean, [bool(v) for v in values]
        elif t in ("Integer", "Enumeration", "Int32"):
            setter, values = (self.fmu.setInt32 if self.fmi3 and t == "Int32" else
                              self.fmu.setInt64 if self.fmi3 else self.fmu.setInteger), [int(v) for v in values]
        elif t in ("Int64", "UInt64", "Int8", "UInt8", "Int16", "UInt16", "UInt32"):
            setter, values = getattr(self.fmu, f"set{t}"), [int(v) for v in values]
        else:
            raise FmuSetupError(f"plant.parameters.{name}: variables of type {t} cannot be set")
        with self._guard(f"setting {name} = {value!r}"):
            setter([var.valueReference], values)

    @property
    def start_values_settable(self) -> bool:
        """The state variables take start values before initialisation (initial exact/approx)."""
        return all(v.initial in ("exact", "approx") or (v.initial is None and v.start is not None
                                                         and v.causality in ("local", "output"))
                   for v in self.states)

    def _set_state_values(self, x: np.ndarray):
        vrs = [v.valueReference for v in self.states]
        setter = self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal
        setter(vrs, [float(v) for v in np.asarray(x, dtype=float)])

    def reset(self, initial_state: np.ndarray | None = None):
        """Back to t = 0 and the FMU's initial state (or ``initial_state``, see ``state_setting``).

        ME sets the continuous states, otherwise start values are set before initialisation
        (re-instantiating); the plain reset restores the FMU state taken after initialisation when
        the FMU can get/set its state, else re-instantiates.
        """
        self.k = None
        if initial_state is not None and self.state_setting == "start":
            self._free()
            self._start(np.asarray(initial_state, dtype=float))
            return
        if self._snapshot is not None:
            with self._guard("fmiSetFMUState"):
                (self.fmu.setFMUState if self.fmi3 else self.fmu.setFMUstate)(self._snapshot)
        else:
            self._free()
            self._start()
        if self.interface == "me":
            with self._guard("fmiSetTime"):
                self.fmu.setTime(0.0)
            self.me.next_event, self.me.z_signs, self.me.changed = self._initial_next_event, None, True
        if initial_state is not None:
            if self.state_setting != "me":
                raise FmuSetupError(f"the FMU {self.md.modelName!r} cannot be put into a chosen state "
                                    "(no Model Exchange states, no settable start values)")
            self.set_me_states(np.asarray(initial_state, dtype=float))

    @property
    def state_setting(self) -> str | None:
        """How a chosen initial state is set: 'me' (continuous states), 'start' (start values) or None."""
        if self.me_states_are_sensor:
            return "me"
        if self.start_values_settable:
            return "start"
        return None

    def set_me_states(self, x: np.ndarray):
        n = len(x)
        buf = (ctypes.c_double * n)(*[float(v) for v in x])
        with self._guard("fmiSetContinuousStates"):
            if self.fmi3:
                self.fmu.fmi3SetContinuousStates(self.fmu.component, buf, n)
            else:
                self.fmu.fmi2SetContinuousStates(self.fmu.component, buf, n)
        self.me.z_signs = None   # the discrete states may not fit the new x: iterate at the next start
        self.me.changed = True

    def _bind_fast_calls(self):
        """The per-step calls with pre-built ctypes arguments, one foreign call each (fmpy checks each
        status and raises FMICallException, translated in ``_guard``): ``set_u``/``get_y`` move
        ``u_buf``/``y_buf``, ``set_du`` the FOH slope in ``du_buf``, ``do_step(t, h)`` for Co-Simulation.
        ``fmu_cs`` and ``fmu_me`` step a period with them."""
        f, c = self.fmu, self.fmu.component
        self.u_buf = (ctypes.c_double * 1)()
        self.y_buf = (ctypes.c_double * 1)()
        n_vr, n = len(self.states), self.n_states
        vr_x = (ctypes.c_uint32 * max(n_vr, 1))(*[v.valueReference for v in self.states])
        self.x_buf = np.zeros(n)           # x[k] as the states' getter writes it (``state`` copies it out)
        x_at = self.x_buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        if n == 0:                         # a static plant: no state to read
            self.get_x = lambda: None
        elif self.fmi3:
            self.get_x = lambda: f.fmi3GetFloat64(c, vr_x, n_vr, x_at, n)
        else:
            self.get_x = lambda: f.fmi2GetReal(c, vr_x, n_vr, x_at)
        vr_u = (ctypes.c_uint32 * 1)(self.u_var.valueReference)
        vr_y = (ctypes.c_uint32 * 1)(self.y_var.valueReference)
        if self.fmi3:
            self.set_u = lambda: f.fmi3SetFloat64(c, vr_u, 1, self.u_buf, 1)
            self.get_y = lambda: f.fmi3GetFloat64(c, vr_y, 1, self.y_buf, 1)
            if self.interface == "cs":
                flags = [ctypes.c_bool() for _ in range(3)]
                last = ctypes.c_double()
                self.do_step = lambda t, h: f.fmi3DoStep(c, t, h, True, ctypes.byref(flags[0]),
                                                          ctypes.byref(flags[1]), ctypes.byref(flags[2]),
                                                          ctypes.byref(last))
        else:
            self.set_u = lambda: f.fmi2SetReal(c, vr_u, 1, self.u_buf)
            self.get_y = lambda: f.fmi2GetReal(c, vr_y, 1, self.y_buf)
            if self.interface == "cs":
                order = (ctypes.c_int * 1)(1)
                self.du_buf = (ctypes.c_double * 1)()
                self.set_du = lambda: f.fmi2SetRealInputDerivatives(c, vr_u, 1, order, self.du_buf)
                self.do_step = lambda t, h: f.fmi2DoStep(c, t, h, True)
        if self.interface == "cs":
            from .native import stepper
            self.stepper, self.stepping = stepper(self, self._stepping_mode)
        if self.interface == "me":
            needs = (getattr(self.kind, "needsCompletedIntegratorStep", True) if self.fmi3
                     else not getattr(self.kind, "completedIntegratorStepNotNeeded", False))
            self.needs_completed_step = bool(needs)
            self.me = MeMaster(self, self._stepping_mode)
            self.stepping = self.me.stepping

    # -- the plant node ---------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """Sensor S: x[k] read from the state variables."""
        from fmpy.fmi1 import FMICallException
        try:
            self.get_x()                   # into x_buf (``_bind_fast_calls``), status checked by fmpy
        except FMICallException as e:
            raise self._fmu_error(e, "reading the states") from None
        return self.x_buf.copy()

    def advance(self, k: int, u: DacOutput, extra_times: np.ndarray | None = None) -> PeriodTrace:
        """Run period k under the DAC output; y, u on the L+1 communication points (and at
        ``extra_times`` ∈ [0, T] relative to the period start, if given)."""
        from fmpy.fmi1 import FMICallException
        self.k = k
        try:                               # ``_guard`` without a context manager's cost per period
            if self.interface == "cs":
                return advance_cs(self, k, u, extra_times)
            return advance_me(self, k, u, extra_times)
        except FMICallException as e:
            raise self._fmu_error(e) from None

    def _free(self):
        if self.fmu is None:
            return
        try:
            if self._snapshot is not None:
                (self.fmu.freeFMUState if self.fmi3 else self.fmu.freeFMUstate)(self._snapshot)
            self.fmu.terminate()
        except Exception:  # noqa: BLE001 - closing after a failure must not mask the failure
            pass
        try:
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        if getattr(self, "me", None) is not None:
            expo = self.me.exponential        # its counts outlive the instance, summed over re-instantiations
            if expo is not None:
                for key, v in (("exponential", expo.steps), ("rejected", expo.rejected),
                               ("handed_to_cvode", expo.fallbacks), ("jacobians", expo.jacobians)):
                    self.me_steps[key] = self.me_steps.get(key, 0) + v
            from .cvode import warning_kind
            for line in self.me.cvode.close():        # logged to a file of its own, never to stderr
                kind = warning_kind(line)
                self.solver_warnings[kind] = self.solver_warnings.get(kind, 0) + 1
            self.me = None
        self.fmu, self._snapshot = None, None

    def close(self):
        self._free()
        shutil.rmtree(self._unzip, ignore_errors=True)
        _OPEN.discard(self)
