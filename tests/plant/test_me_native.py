"""Model Exchange with the right-hand side and event indicators in C (``cosim.plant.native.me``): the
Python callbacks' results to the bit for hold DACs (same FMI calls in the same order, same CVODE calls),
to the integration tolerance for the ideal DAC (its Fourier sum is evaluated differently); FMI failures
inside CVODE named as from Python; discard is recoverable; the fallback says why."""
import ctypes
from ctypes import CFUNCTYPE, POINTER, c_double, c_int, c_size_t, c_uint, c_void_p
from types import SimpleNamespace

import numpy as np
import pytest

from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.plant.build import build_plant_fmu
from cosim.plant.cvode import Cvode
from cosim.plant.fmu import FmuPlant
from cosim.plant.fmu_me import MeMaster
from cosim.plant.interface import DacOutput
from cosim.plant.native.me import MeKernel, fourier_of, kernel_library

from .exported_fmus import build_limited, export_pythonfmu3
from .test_third_party_fmu import MASS_DAMPER, PLANT3_SOURCE, _gemseo_fmu

T, M, L = 2 * np.pi, 3, 28
LIMITS = {"ulim": 0.8, "ylim": 0.05, "t_on": 1.37, "w_on": 3.0}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("me_native")
    out = {"2.0": build_plant_fmu("2.0", 2, tmp), "3.0": build_plant_fmu("3.0", 2, tmp)}
    try:
        out["om"] = _gemseo_fmu("Mass_Damper.fmu", tmp)
    except pytest.skip.Exception:
        pass
    try:
        out["pythonfmu3"] = export_pythonfmu3(PLANT3_SOURCE, "PaperPlant3", tmp)
        out["limited"] = build_limited(tmp)
    except pytest.skip.Exception:
        pass
    return out


def _periods(path, kind, stepping, periods=3, extra=None, basis=(T, M), **kw):
    dac = Dac(Basis(basis[0], basis[1], "real"), kind, L)
    rng = np.random.default_rng(1)
    plant = FmuPlant(path, dac, interface="me", stepping=stepping, **kw)
    try:
        traces = [plant.advance(k, DacOutput.of(dac, rng.standard_normal(2 * basis[1] + 1)), extra)
                  for k in range(periods)]
        ys = np.concatenate([tr.y for tr in traces] + [tr.y_extra for tr in traces if tr.y_extra is not None])
        return ys, plant.state(), plant.stepping, dict(plant.me.events)
    finally:
        plant.close()


@pytest.mark.parametrize("name, kind, kw", [
    ("2.0", "foh", {}), ("2.0", "zoh", {}), ("3.0", "foh", {}), ("3.0", "zoh", {}),
    ("2.0", "foh", dict(extra=np.array([0.1, 1.234, 5.0]))),                        # outputs off the grid
    ("om", "foh", dict(input_name="f", output_name="y", parameters=MASS_DAMPER)),   # OpenModelica, FMI 2.0
    ("pythonfmu3", "zoh", {}),                                                      # PythonFMU3, FMI 3.0
    ("limited", "zoh", dict(parameters=LIMITS, basis=(1.0, 2))),        # state, input and time events
])
def test_c_right_hand_side_gives_the_python_periods_to_the_bit(fmus, name, kind, kw):
    if name not in fmus:
        pytest.skip(f"{name} FMU not available")
    kw.setdefault("solver", "bdf")         # CVODE's callbacks in C against in Python (the exponential steps need C)
    y_c, x_c, how_c, ev_c = _periods(fmus[name], kind, "auto", **kw)
    y_py, x_py, how_py, ev_py = _periods(fmus[name], kind, "python", **kw)
    assert how_c == "C (cosim/plant/native/me_rhs.c)" and how_py == "Python (plant.stepping = 'python')"
    assert np.array_equal(y_c, y_py) and np.array_equal(x_c, x_py) and ev_c == ev_py
    if name == "limited":
        assert ev_c["state"] > 0 and ev_c["input"] > 0 and ev_c["time"] == 1, ev_c


def test_ideal_dac_in_c_agrees_with_python_to_the_tolerance(fmus):
    y_c, x_c, _, _ = _periods(fmus["2.0"], "ideal", "auto")
    y_py, x_py, _, _ = _periods(fmus["2.0"], "ideal", "python")
    assert np.max(np.abs(y_c - y_py)) < 1e-9 and np.max(np.abs(x_c - x_py)) < 1e-9


def test_the_c_input_is_the_dac_evaluator(fmus):
    """The ideal DAC's u(t) in C (harmonics by rotation) against ``Dac.evaluator``; M = 50 as in the paper."""
    dac = Dac(Basis(T, 50, "real"), "ideal", 800)
    theta = np.random.default_rng(3).standard_normal(101)
    plant = FmuPlant(fmus["2.0"], dac, interface="me")
    try:
        k = plant.me.kernel
        k.fourier(fourier_of(dac, theta), 10 * T)
        ts = np.random.default_rng(4).uniform(0.0, T, 200)
        ref = dac.evaluator(theta)
        assert max(abs(k.input(10 * T + t) - ref(t)) for t in ts) < 1e-13 * np.max(np.abs(theta)) * 101
        k.hold(0.25, -3.0, 1.5)
        assert k.input(2.0) == 0.25 + -3.0 * (2.0 - 1.5)
    finally:
        plant.close()


def test_no_python_callback_runs_on_the_c_path(fmus, monkeypatch):
    calls = []
    monkeypatch.setattr(MeMaster, "_rhs", lambda self, *a: calls.append(a))
    monkeypatch.setattr(MeMaster, "_roots", lambda self, *a: calls.append(a))
    dac = Dac(Basis(T, M, "real"), "foh", L)
    plant = FmuPlant(fmus["2.0"], dac, interface="me")
    try:
        plant.advance(0, DacOutput.of(dac, np.ones(2 * M + 1)))
        assert not calls and plant.me.kernel.d.rhs_evals > L
    finally:
        plant.close()


# -- the kernel against a fake FMU: x' = -x + u, statuses chosen by the test --------------------------
_SET_TIME = CFUNCTYPE(c_int, c_void_p, c_double)
_VEC_IN = CFUNCTYPE(c_int, c_void_p, POINTER(c_double), c_size_t)
_VEC_OUT = CFUNCTYPE(c_int, c_void_p, POINTER(c_double), c_size_t)
_SET_REAL = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double))


class FakeFmu:
    """fmi2 functions of x' = -x + u; ``derivative_status(t, call)`` is GetDerivatives' status."""

    def __init__(self, derivative_status=lambda t, call: 0, set_real_status=0):
        self.t = self.x = self.u = 0.0
        self.calls = 0

        def set_time(c, t):
            self.t = t
            return 0

        def set_x(c, x, n):
            self.x = x[0]
            return 0

        def set_real(c, vr, n, v):
            self.u = v[0]
            return set_real_status

        def get_dx(c, dx, n):
            self.calls += 1
            dx[0] = -self.x + self.u
            return derivative_status(self.t, self.calls)

        fns = dict(fmi2SetTime=_SET_TIME(set_time), fmi2SetContinuousStates=_VEC_IN(set_x),
                   fmi2SetReal=_SET_REAL(set_real), fmi2GetDerivatives=_VEC_OUT(get_dx),
                   fmi2GetEventIndicators=_VEC_OUT(lambda c, z, n: 0), fmi2GetReal=_SET_REAL(lambda *a: 0))
        self.dll, self.component = SimpleNamespace(**fns), None


def _python_rhs(fmu):
    """MeMaster._rhs's calls on the fake FMU, raising as fmpy's wrappers do."""
    from fmpy.fmi1 import FMICallException
    fns = fmu.dll

    def rhs(t, x, dx):
        for name, status in (("fmi2SetTime", fns.fmi2SetTime(None, t)),
                             ("fmi2SetContinuousStates", fns.fmi2SetContinuousStates(None, x, 1)),
                             ("fmi2SetReal", fns.fmi2SetReal(None, (c_uint * 1)(1), 1, (c_double * 1)(1.0))),
                             ("fmi2GetDerivatives", fns.fmi2GetDerivatives(None, dx, 1))):
            if status > 1:
                raise FMICallException(name, status)
    return rhs


def _integrate(fmu, path, t_end=1.0, max_steps=5000):
    lib, reason = kernel_library()
    assert lib is not None, reason
    kernel = MeKernel(lib, fmu, False, 1, 0, 1, 2, completed=False)
    kernel.hold(1.0, 0.0, 0.0)
    cv = (Cvode(1, 0, None, None, 1e-10, 1e-12, max_steps, native=kernel) if path == "c" else
          Cvode(1, 0, _python_rhs(fmu), None, 1e-10, 1e-12, max_steps))
    try:
        cv.restart(0.0, np.zeros(1))
        t, _ = cv.advance(t_end, t_end)
        return t, cv.x[0], kernel
    finally:
        cv.close()


@pytest.mark.parametrize("path", ["c", "python"])
def test_kernel_integrates_the_fake_fmu(path):
    fmu = FakeFmu()
    t, x, kernel = _integrate(fmu, path)
    assert t == 1.0 and abs(x - (1.0 - np.exp(-1.0))) < 1e-9 and fmu.calls > 10
    assert (kernel.d.rhs_evals == fmu.calls) == (path == "c")


@pytest.mark.parametrize("path", ["c", "python"])
def test_a_discard_is_recoverable_cvode_retries_with_a_smaller_step(path):
    fmu = FakeFmu(derivative_status=lambda t, call: 2 if call in (20, 21, 40) else 0)
    t, x, kernel = _integrate(fmu, path)
    assert t == 1.0 and abs(x - (1.0 - np.exp(-1.0))) < 1e-9 and fmu.calls > 40
    if path == "c":
        assert kernel.d.status == 2 and kernel.d.call == 3        # seen, and recovered from


@pytest.mark.parametrize("path", ["c", "python"])
def test_discard_without_end_names_the_function(path):
    from fmpy.fmi1 import FMICallException
    fmu = FakeFmu(derivative_status=lambda t, call: 2 if t > 0.5 else 0)
    with pytest.raises(FMICallException) as err:
        _integrate(fmu, path)
    assert (err.value.function, err.value.status) == ("fmi2GetDerivatives", 2)


@pytest.mark.parametrize("path", ["c", "python"])
def test_an_error_stops_cvode_at_once(path):
    from fmpy.fmi1 import FMICallException
    fmu = FakeFmu(set_real_status=3)
    with pytest.raises(FMICallException) as err:
        _integrate(fmu, path)
    assert (err.value.function, err.value.status) == ("fmi2SetReal", 3)
    assert fmu.calls == (0 if path == "c" else 1)   # C asks for no derivative after the failing SetReal


def test_c_function_pointers_are_what_cvode_gets():
    """CVodeInit receives the kernel's own C functions (their addresses as CFUNCTYPE), not Python thunks."""
    lib, _ = kernel_library()
    kernel = MeKernel(lib, FakeFmu(), False, 1, 0, 1, 2, completed=False)
    cv = Cvode(1, 0, None, None, 1e-10, 1e-12, native=kernel)
    try:
        assert ctypes.cast(cv._f, c_void_p).value == ctypes.cast(lib.cosim_me_rhs, c_void_p).value
    finally:
        cv.close()
