"""The project's linear plant FMU (fmus/linear_plant, cosim/plant/build.py), driven through fmpy.

References are computed here independently of the C code: scipy.linalg.expm of the augmented
matrix, the closed form x(T) = e^{AT}(x0 - x_ss) + x_ss for held inputs, and solve_ivp.
"""

import os
import shutil

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from fmpy import calloc, extract, free, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from cosim.plant.build import FmuBuildError, build_plant_fmu, default_parameters, value_references

T = 2 * np.pi
A2 = np.array([[0.0, 1.0], [-50.0, -15.0]])  # alpha = 5, beta = 10
B2 = np.array([0.0, 1.0])
RTOL = 1e-9

# third-order plant (s+1)(s+2)(s+3) = s^3 + 6 s^2 + 11 s + 6, with feedthrough
A3 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
B3 = np.array([0.0, 0.0, 1.0])
C3 = np.array([2.0, -1.0, 0.5])
D3 = 0.25


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    paths = {"2.0": build_plant_fmu("2.0", 2, out), "3.0": build_plant_fmu("3.0", 2, out),
             "2.0-nx3": build_plant_fmu("2.0", 3, out)}
    return {k: (p, read_model_description(p), extract(p, unzipdir=out / (p.stem + "-x")))
            for k, p in paths.items()}


def rel_err(x, ref):
    return np.linalg.norm(np.asarray(x) - ref) / np.linalg.norm(ref)


def ramp_step(A, b, x, u, du, h):
    """x(h) for xdot = A x + b (u + du t), from expm of the augmented matrix (scipy)."""
    n = len(x)
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n], M[n, n + 1] = A, b, 1.0
    return (scipy.linalg.expm(M * h) @ np.concatenate([x, [u, du]]))[:n]


def held_exact(A, b, x0, u, t):
    """x(t) = e^{At}(x0 - x_ss) + x_ss, x_ss = -A^{-1} b u."""
    x_ss = -np.linalg.solve(A, b) * u
    return scipy.linalg.expm(A * t) @ (x0 - x_ss) + x_ss


def param_values(nx, A=None, b=None, c=None, d=None, x0=None):
    """{name: value} for the FMU's scalar parameters."""
    out = {}
    if A is not None:
        out.update({f"A[{i + 1},{j + 1}]": A[i, j] for i in range(nx) for j in range(nx)})
    for name, v in (("b", b), ("c", c), ("x0", x0)):
        if v is not None:
            out.update({f"{name}[{i + 1}]": v[i] for i in range(nx)})
    if d is not None:
        out["d"] = d
    return out


class Logger:
    """FMI 2.0 callbacks that keep the FMU's log messages."""

    def __init__(self):
        self.messages = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, msg: self.messages.append(msg.decode()))
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


def cs2(fmu_entry, params=None, logger=None, logging_on=False):
    """An initialised FMI 2.0 Co-Simulation instance with parameters applied."""
    _, md, unzip = fmu_entry
    nx = md.numberOfContinuousStates
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate(callbacks=logger.callbacks if logger else None, loggingOn=logging_on)
    fmu.setupExperiment(startTime=0.0)
    vr = value_references(nx)
    for name, value in (params or {}).items():
        fmu.setReal([vr[name]], [value])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, vr, [vr[f"x[{i + 1}]"] for i in range(nx)]


def test_model_description_is_valid(fmus):
    for path, md, _ in fmus.values():
        assert validate_fmu(str(path)) == []
        names = [v.name for v in md.modelVariables]
        vr = value_references(md.numberOfContinuousStates)
        assert all(v.valueReference == vr[v.name] for v in md.modelVariables)
        assert {"u", "y", "x[1]", "der(x[1])", "A[2,1]", "b[1]", "c[1]", "d", "x0[1]"} <= set(names)
    md2 = fmus["2.0"][1]
    assert md2.coSimulation.canInterpolateInputs and md2.coSimulation.canGetAndSetFMUstate
    start = {v.name: float(v.start) for v in md2.modelVariables if v.causality == "parameter"}
    assert start == {k: float(v) for k, v in param_values(2, **default_parameters(2)).items()}
    assert start["A[2,1]"] == -50.0 and start["c[1]"] == -5.0


@pytest.mark.parametrize("x0", [np.zeros(2), np.array([0.7, -2.0])])
def test_cs2_held_input_one_period(fmus, x0):
    fmu, vr, vx = cs2(fmus["2.0"], param_values(2, x0=x0))
    fmu.setReal([vr["u"]], [1.5])
    fmu.doStep(0.0, T)
    assert rel_err(fmu.getReal(vx), held_exact(A2, B2, x0, 1.5, T)) <= RTOL
    fmu.terminate()
    fmu.freeInstance()


def test_cs2_ramp_input_one_period(fmus):
    x0, u0, du = np.array([0.3, 0.1]), 0.5, 0.3
    fmu, vr, vx = cs2(fmus["2.0"], param_values(2, x0=x0))
    fmu.setReal([vr["u"]], [u0])
    fmu.setRealInputDerivatives([vr["u"]], [1], [du])
    fmu.doStep(0.0, T)
    x = fmu.getReal(vx)
    sol = scipy.integrate.solve_ivp(lambda t, x: A2 @ x + B2 * (u0 + du * t), (0, T), x0,
                                    method="DOP853", rtol=1e-13, atol=1e-15)
    assert rel_err(x, sol.y[:, -1]) <= RTOL
    assert rel_err(x, ramp_step(A2, B2, x0, u0, du, T)) <= RTOL
    # the slope stays in effect for the next step, continuing the ramp from u(T)
    assert fmu.getReal([vr["u"]])[0] == pytest.approx(u0 + du * T, rel=1e-15)
    fmu.doStep(T, 0.5)
    assert rel_err(fmu.getReal(vx), ramp_step(A2, B2, x0, u0, du, T + 0.5)) <= RTOL


def test_cs2_400_substeps_piecewise_linear(fmus):
    """Piecewise-linear input through samples of sin(10 t) + cos(5 t); one expm for 400 steps."""
    n, x0 = 400, np.array([1.0, -1.0])
    h = T / n
    t = np.arange(n + 1) * h
    us = np.sin(10 * t) + np.cos(5 * t)
    logger = Logger()
    fmu, vr, vx = cs2(fmus["2.0"], param_values(2, x0=x0), logger=logger, logging_on=True)
    x_ref = x0.copy()
    for k in range(n):
        du = (us[k + 1] - us[k]) / h
        fmu.setReal([vr["u"]], [us[k]])
        fmu.setRealInputDerivatives([vr["u"]], [1], [du])
        fmu.doStep(k * h, h)
        x_ref = ramp_step(A2, B2, x_ref, us[k], du, h)
    assert rel_err(fmu.getReal(vx), x_ref) <= RTOL
    assert sum("computing expm" in m for m in logger.messages) == 1


def test_cs2_third_order_plant(fmus):
    x0, u0, du = np.array([1.0, -0.5, 0.2]), -0.4, 0.15
    fmu, vr, vx = cs2(fmus["2.0-nx3"], param_values(3, A=A3, b=B3, c=C3, d=D3, x0=x0))
    assert fmu.getReal(vx) == list(x0)
    fmu.setReal([vr["u"]], [u0])
    fmu.setRealInputDerivatives([vr["u"]], [1], [du])
    fmu.doStep(0.0, T)
    x = np.array(fmu.getReal(vx))
    sol = scipy.integrate.solve_ivp(lambda t, x: A3 @ x + B3 * (u0 + du * t), (0, T), x0,
                                    method="DOP853", rtol=1e-13, atol=1e-15)
    assert rel_err(x, sol.y[:, -1]) <= RTOL
    y, = fmu.getReal([vr["y"]])
    assert y == pytest.approx(C3 @ x + D3 * (u0 + du * T), rel=1e-14)
    dx = fmu.getReal([vr[f"der(x[{i + 1}])"] for i in range(3)])
    np.testing.assert_allclose(dx, A3 @ x + B3 * (u0 + du * T), rtol=1e-13)


def test_cs2_fmu_state_round_trip(fmus):
    fmu, vr, vx = cs2(fmus["2.0"])
    fmu.setReal([vr["u"]], [1.0])
    fmu.doStep(0.0, 0.1)
    state = fmu.getFMUstate()
    fmu.doStep(0.1, 0.2)
    first = fmu.getReal(vx)
    fmu.setReal([vr["u"]], [-3.0])
    fmu.doStep(0.3, 0.2)
    fmu.setFMUstate(state)
    fmu.doStep(0.1, 0.2)
    assert fmu.getReal(vx) == first
    restored = fmu.deSerializeFMUstate(fmu.serializeFMUstate(state))
    fmu.setFMUstate(restored)
    fmu.doStep(0.1, 0.2)
    assert fmu.getReal(vx) == first
    fmu.freeFMUstate(state)
    fmu.freeFMUstate(restored)


def test_cs2_errors_are_logged(fmus):
    logger = Logger()
    fmu, vr, _ = cs2(fmus["2.0"], logger=logger)
    with pytest.raises(FMICallException):
        fmu.setReal([vr["A[1,1]"]], [1.0])
    assert "fmi2SetReal" in logger.messages[-1] and "A[1,1]" in logger.messages[-1]
    assert "fixed" in logger.messages[-1]
    with pytest.raises(FMICallException):
        fmu.setReal([vr["u"]], [float("nan")])
    assert "not finite" in logger.messages[-1] and "u" in logger.messages[-1]
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([vr["u"]], [1], [float("inf")])
    with pytest.raises(FMICallException):
        fmu.doStep(1.0, 0.1)  # the FMU is at t = 0
    assert "fmi2DoStep" in logger.messages[-1]


def test_me2_cvode_constant_input(fmus):
    """CVode's error control is local and relative (rtol 1e-10): expect ~1e-8, check 1e-6."""
    path, md, _ = fmus["2.0"]
    x0 = np.array([0.4, 0.0])
    res = simulate_fmu(path, fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                       stop_time=T, output_interval=T / 50, start_values={"u": 2.0, "x0[1]": x0[0]},
                       output=["x[1]", "x[2]"])
    x = np.array([res["x[1]"][-1], res["x[2]"][-1]])
    assert res["time"][-1] == pytest.approx(T)
    assert rel_err(x, held_exact(A2, B2, x0, 2.0, T)) <= 1e-6


def test_me2_directional_derivative(fmus):
    _, md, unzip = fmus["2.0"]
    fmu = FMU2Model(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.modelExchange.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    vr = value_references(2)
    ders = [vr["der(x[1])"], vr["der(x[2])"], vr["y"]]
    np.testing.assert_array_equal(fmu.getDirectionalDerivative(ders, [vr["x[1]"]], [1.0]), [0.0, -50.0, -5.0])
    np.testing.assert_array_equal(fmu.getDirectionalDerivative(ders, [vr["u"]], [1.0]), [0.0, 1.0, 0.0])


def test_cs3_held_input(fmus):
    _, md, unzip = fmus["3.0"]
    x0 = np.array([0.7, -2.0])
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.enterInitializationMode(startTime=0.0)
    vr = value_references(2)
    fmu.setFloat64([vr["x0[1]"], vr["x0[2]"]], list(x0))
    fmu.exitInitializationMode()
    vx = [vr["x[1]"], vr["x[2]"]]
    fmu.setFloat64([vr["u"]], [1.5])
    fmu.doStep(0.0, T)
    assert rel_err(fmu.getFloat64(vx), held_exact(A2, B2, x0, 1.5, T)) <= RTOL
    # 400 held sub-steps with a zero-order-hold sampled input
    n, h = 400, T / 400
    x_ref = held_exact(A2, B2, x0, 1.5, T)
    for k in range(n):
        uk = np.sin(10 * k * h) + np.cos(5 * k * h)
        fmu.setFloat64([vr["u"]], [uk])
        fmu.doStep(T + k * h, h)
        x_ref = ramp_step(A2, B2, x_ref, uk, 0.0, h)
    assert rel_err(fmu.getFloat64(vx), x_ref) <= RTOL
    state = fmu.getFMUState()
    fmu.doStep(2 * T, 0.1)
    after = fmu.getFloat64(vx)
    fmu.setFMUState(state)
    fmu.doStep(2 * T, 0.1)
    assert fmu.getFloat64(vx) == after
    fmu.freeFMUState(state)
    with pytest.raises(FMICallException):
        fmu.setFloat64([vr["d"]], [1.0])
    fmu.terminate()
    fmu.freeInstance()


def test_me3_cvode_constant_input(fmus):
    path, _, _ = fmus["3.0"]
    res = simulate_fmu(path, fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                       stop_time=T, output_interval=T / 50, start_values={"u": 2.0, "x0[2]": 1.0},
                       output=["x[1]", "x[2]"])
    x = np.array([res["x[1]"][-1], res["x[2]"][-1]])
    assert rel_err(x, held_exact(A2, B2, np.array([0.0, 1.0]), 2.0, T)) <= 1e-6


def test_build_cache(tmp_path):
    first = build_plant_fmu("2.0", 2, tmp_path)
    mtime = first.stat().st_mtime_ns
    assert build_plant_fmu("2.0", 2, tmp_path) == first
    assert first.stat().st_mtime_ns == mtime
    assert build_plant_fmu("2.0", 4, tmp_path) != first
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".fmu", ".fmu"]  # no temp files left


def test_build_without_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc-program")
    monkeypatch.setenv("PATH", "")
    with pytest.raises(FmuBuildError, match=r"set \$CC or install gcc, e\.g\. `apt-get install gcc`"):
        build_plant_fmu("2.0", 2, tmp_path, force=True)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_build_reports_compiler_stderr(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", f"{shutil.which('gcc')} -include no_such_header_xyz.h")
    with pytest.raises(FmuBuildError, match="no_such_header_xyz.h"):
        build_plant_fmu("3.0", 2, tmp_path)
    assert not any(tmp_path.iterdir())


def test_a_plant_never_closed_leaves_no_extraction_behind(tmp_path):
    """A program that opens an FMU plant and exits without close(): the instance is freed and its cosim-fmu-*
    directory removed at interpreter exit."""
    import subprocess
    import sys
    code = ("import sys, numpy as np\nfrom cosim.model.basis import Basis\nfrom cosim.model.dac import Dac\n"
            "from cosim.plant.fmu import FmuPlant\n"
            f"p = FmuPlant({str(build_plant_fmu('2.0', 2, tmp_path))!r}, Dac(Basis(2 * np.pi, 3, 'real'), 'zoh', 20))\n"
            "print(p._unzip)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    unzip = out.stdout.strip()
    assert "cosim-fmu-" in unzip and not os.path.exists(unzip)
