"""FMUs exported at test time by a third-party exporter (PythonFMU3, PyPI ``pythonfmu3``), among them one with events.

``Limited``: the paper plant (s − 5)/((s + 5)(s + 10)) with an input limiter, an output limiter and a
step disturbance, written the way modelling tools export such models — the limiters' modes are
discrete states that change only in the FMU's event update:

    x1' = x2,  x2' = −k x1 − d x2 + sat_ulim(u) + w(t),   y = sat_ylim(−5 x1 + x2),
    w(t) = 0 for t < t_on, w_on after (a time event announced by nextEventTime).

Event indicators: u − ulim, u + ulim (input events), y_raw − ylim, y_raw + ylim (state events).
Model Exchange therefore sees the limits only if the master handles events.  Its Co-Simulation
``do_step`` integrates the same model with RK4 at h ≤ 1e-4 and the limits applied inside every stage —
a reference that does not depend on any event handling.
"""
from __future__ import annotations

from pathlib import Path

LIMITED_SOURCE = '''
from pythonfmu3 import (CoSimulation, Float64, Fmi3Causality, Fmi3Initial, Fmi3SlaveBase, Fmi3Variability,
                        ModelExchange)
from pythonfmu3.modelexchange import Fmi3UpdateDiscreteStatesResult


def _mode(v, lim, old=0.0, eps=1e-8):
    """The limiter's mode after an event at v, with the hysteresis ε of Modelica relations: at a state
    event v sits on the threshold (to the root finder's tolerance), so the relation flips there."""
    if old == 0.0:
        return 1.0 if v > lim - eps else -1.0 if v < -lim + eps else 0.0
    if old == 1.0:
        return 1.0 if v > lim + eps else -1.0 if v < -lim + eps else 0.0
    return -1.0 if v < -lim - eps else 1.0 if v > lim - eps else 0.0


class Limited(Fmi3SlaveBase, ModelExchange, CoSimulation):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.u, self.x1, self.x2, self.der_x1, self.der_x2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        self.k, self.d, self.ulim, self.ylim, self.t_on, self.w_on = 50.0, 15.0, 1e9, 1e9, 1e9, 0.0
        self.umode, self.ymode, self.w = 0.0, 0.0, 0.0
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(Float64("u", causality=C.input, variability=V.continuous, start=0.0))
        self.register_variable(Float64("y", causality=C.output, variability=V.continuous,
                                       getter=lambda: self.output(self.x1, self.x2, self.ymode)))
        self.register_variable(Float64("x1", causality=C.local, variability=V.continuous, start=0.0,
                                       initial=Fmi3Initial.exact))
        self.register_variable(Float64("der_x1", causality=C.local, variability=V.continuous, derivative=3))
        self.register_variable(Float64("x2", causality=C.local, variability=V.continuous, start=0.0,
                                       initial=Fmi3Initial.exact))
        self.register_variable(Float64("der_x2", causality=C.local, variability=V.continuous, derivative=5))
        for name in ("k", "d", "ulim", "ylim", "t_on", "w_on"):
            self.register_variable(Float64(name, causality=C.parameter, variability=V.fixed,
                                           start=getattr(self, name)))
        for i, name in enumerate(("z_u_high", "z_u_low", "z_y_high", "z_y_low")):   # the event indicators
            self.register_variable(Float64(name, causality=C.local, variability=V.continuous,
                                           getter=lambda i=i: self.get_event_indicators()[i]),
                                   has_event_indicator=True)
        for name in ("umode", "ymode", "w"):
            self.register_variable(Float64(name, causality=C.local, variability=V.discrete, start=0.0,
                                           initial=Fmi3Initial.exact))

    def applied(self, u, umode):
        return self.ulim * umode if umode else u

    def output(self, x1, x2, ymode):
        return self.ylim * ymode if ymode else -5.0 * x1 + x2

    def f(self, a, b, u, w):
        return b, -self.k * a - self.d * b + u + w

    def get_continuous_state_derivatives(self):
        self.der_x1, self.der_x2 = self.f(self.x1, self.x2, self.applied(self.u, self.umode), self.w)
        return [self.der_x1, self.der_x2]

    def get_event_indicators(self):
        y_raw = -5.0 * self.x1 + self.x2
        return [self.u - self.ulim, self.u + self.ulim, y_raw - self.ylim, y_raw + self.ylim]

    def update_discrete_states(self):
        self.umode = _mode(self.u, self.ulim, self.umode)
        self.ymode = _mode(-5.0 * self.x1 + self.x2, self.ylim, self.ymode)
        self.w = self.w_on if self.time >= self.t_on else 0.0
        pending = self.time < self.t_on
        return Fmi3UpdateDiscreteStatesResult(nextEventTimeDefined=pending,
                                              nextEventTime=self.t_on if pending else 0.0)

    def do_step(self, current_time, step_size):
        n = max(1, int(step_size / 1e-4 + 0.999999))
        h = step_size / n
        sat = lambda v, lim: max(-lim, min(lim, v))
        u = sat(self.u, self.ulim)
        for i in range(n):
            t = current_time + i * h
            w = lambda s: self.w_on if s >= self.t_on else 0.0
            a, b = self.x1, self.x2
            k1 = self.f(a, b, u, w(t))
            k2 = self.f(a + h / 2 * k1[0], b + h / 2 * k1[1], u, w(t + h / 2))
            k3 = self.f(a + h / 2 * k2[0], b + h / 2 * k2[1], u, w(t + h / 2))
            k4 = self.f(a + h * k3[0], b + h * k3[1], u, w(t + h))
            self.x1 = a + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            self.x2 = b + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.time = current_time + step_size
        self.ymode = _mode(-5.0 * self.x1 + self.x2, self.ylim, eps=0.0)
        self.umode = 0.0
        return True
'''
# CS leaves umode at 0 and applies sat() directly; y's limiter is applied at the communication points.


#: the source exported under each model name in this process: PythonFMU3 imports the model's module by its name,
#: so a second, different model of the same name loaded in one process would run the first one's class
_EXPORTED: dict[str, str] = {}


def export_pythonfmu3(source: str, name: str, dest: Path) -> Path:
    """The FMU of the PythonFMU3 class ``name`` in ``source``, exported into ``dest`` by PythonFMU3's
    ``FmuBuilder`` (skips the test when the exporter is not installed).  A name already exported here with another
    source is an error: pick a name of its own (the two would share one class at run time)."""
    import pytest
    if _EXPORTED.setdefault(name, source) != source:
        raise ValueError(f"PythonFMU3 model name {name!r} is already exported with another source in this process: "
                         "give the model a name of its own")
    builder = pytest.importorskip("pythonfmu3").FmuBuilder
    script = Path(dest) / f"{name}.py"
    script.write_text(source)
    return Path(builder.build_FMU(script, dest=dest, needsExecutionTool="false"))


def build_limited(dest: Path) -> Path:
    """The ``Limited`` FMU (FMI 3.0, ME + CS)."""
    return export_pythonfmu3(LIMITED_SOURCE, "Limited", dest)


# ODE models the way an exporter writes them: Model Exchange gives the derivatives, Co-Simulation's ``do_step``
# integrates them itself — RK4 at h ≤ 1e-3 (``cs = "rk4"``), or one explicit Euler step per communication step
# (``cs = "euler"``, what some exports do: its result depends on the step).  ``f`` is the body of
# ``f(self, x, u)`` returning the derivatives, ``y`` an expression of ``x`` (the state list) and the parameters.
ODE_TEMPLATE = '''
import math

from pythonfmu3 import CoSimulation, Float64, Fmi3Causality, Fmi3Initial, Fmi3SlaveBase, Fmi3Variability, ModelExchange


class {name}(Fmi3SlaveBase, ModelExchange, CoSimulation):
    STATES = {states!r}
    PARAMS = {params!r}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.u = 0.0, 0.0
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(Float64("u", causality=C.input, variability=V.continuous, start=0.0))
        self.register_variable(Float64("y", causality=C.output, variability=V.continuous,
                                       getter=lambda: self.output(self.x())))
        vr = 3
        for s in self.STATES:
            setattr(self, s, 0.0)
            setattr(self, "der_" + s, 0.0)
            self.register_variable(Float64(s, causality=C.local, variability=V.continuous, start=0.0,
                                           initial=Fmi3Initial.exact))
            self.register_variable(Float64("der_" + s, causality=C.local, variability=V.continuous, derivative=vr))
            vr += 2
        for p, v in self.PARAMS.items():
            setattr(self, p, v)
            self.register_variable(Float64(p, causality=C.parameter, variability=V.fixed, start=v))

    def x(self):
        return [getattr(self, s) for s in self.STATES]

    def f(self, x, u):
{f}

    def output(self, x):
        return {y}

    def get_continuous_state_derivatives(self):
        d = self.f(self.x(), self.u)
        for s, v in zip(self.STATES, d):
            setattr(self, "der_" + s, v)
        return d

    def do_step(self, current_time, step_size):
        x, u = self.x(), self.u
        if {euler}:
            x = [a + step_size * b for a, b in zip(x, self.f(x, u))]
        else:
            n = max(1, int(step_size / 1e-3 + 0.999999))
            h = step_size / n
            for _ in range(n):
                k1 = self.f(x, u)
                k2 = self.f([a + h / 2 * b for a, b in zip(x, k1)], u)
                k3 = self.f([a + h / 2 * b for a, b in zip(x, k2)], u)
                k4 = self.f([a + h * b for a, b in zip(x, k3)], u)
                x = [a + h / 6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(x, k1, k2, k3, k4)]
        for s, v in zip(self.STATES, x):
            setattr(self, s, v)
        self.time = current_time + step_size
        return True
'''


def build_ode(name: str, states: list[str], f: str, y: str, dest: Path, params: dict | None = None,
              cs: str = "rk4") -> Path:
    """An FMI 3.0 ME + CS FMU of ẋ = f(x, u), y = y(x) (see ``ODE_TEMPLATE``)."""
    body = "\n".join("        " + line for line in f.strip().splitlines())
    source = ODE_TEMPLATE.format(name=name, states=states, params=params or {}, f=body, y=y, euler=cs == "euler")
    return export_pythonfmu3(source, name, dest)


def _linear_f(A, b) -> str:
    rows = ", ".join(" + ".join([f"{a!r} * x[{j}]" for j, a in enumerate(row) if a] + [f"{bi!r} * u"] if bi else
                                [f"{a!r} * x[{j}]" for j, a in enumerate(row) if a] or ["0.0"])
                     for row, bi in zip(A, b))
    return f"return [{rows}]"


def _two_mass(m1=1.0, m2=0.5, c=40.0, d=0.4, b1=1.0, b2=0.5):
    """Two masses on a spring-damper, force u on the first, y the second's position (4 states)."""
    A = [[0.0, 1.0, 0.0, 0.0], [-c / m1, -(d + b1) / m1, c / m1, d / m1],
         [0.0, 0.0, 0.0, 1.0], [c / m2, d / m2, -c / m2, -(d + b2) / m2]]
    return ["p1", "v1", "p2", "v2"], A, [0.0, 1.0 / m1, 0.0, 0.0], 2


def _dc_motor(R=1.0, Lm=0.005, K=0.05, J=0.01, b=0.001):
    """A DC motor: voltage u, current i (electrical time constant Lm/R = 5 ms), speed y = ω (2 states)."""
    return ["i", "w"], [[-R / Lm, -K / Lm], [K / J, -b / J]], [1.0 / Lm, 0.0], 1


#: name → (state names, A, b, index of the output state)
LINEAR_MODELS = {"TwoMass": _two_mass(), "DcMotor": _dc_motor()}


def build_linear(name: str, dest: Path, gain: float = 1.0, cs: str = "rk4", model_name: str | None = None) -> Path:
    """One of ``LINEAR_MODELS`` as an FMI 3.0 ME + CS FMU, its output scaled by the parameter ``gain``.
    ``model_name``: the FMU's own (default ``name``) — two PythonFMU3 exports of one model name loaded in one
    process share the first one's Python class, defaults included."""
    states, A, b, output = LINEAR_MODELS[name]
    return build_ode(model_name or name, states, _linear_f(A, b), f"self.gain * x[{output}]", dest,
                     params={"gain": gain}, cs=cs)
