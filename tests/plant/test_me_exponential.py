"""Model Exchange by exponential knot steps (``cosim.plant.me_exponential``, ``plant.solver = 'auto'``): exact
for a linear FMU against an independent reference (the hold response by scipy's expm of the augmented
matrix, per knot), the check that hands a nonlinear model to CVODE, and who gets the steps."""
import numpy as np
import pytest
import scipy.linalg

from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.plant.build import build_plant_fmu
from cosim.plant.fmu import FmuPlant
from cosim.plant.interface import DacOutput

from .exported_fmus import LINEAR_MODELS, build_limited, build_linear, build_ode

T, M, L, PERIODS = 2 * np.pi, 5, 40, 3
A_PAPER, B_PAPER, C_PAPER = np.array([[0.0, 1.0], [-50.0, -15.0]]), np.array([0.0, 1.0]), np.array([-5.0, 1.0])


def _thetas(n):
    rng = np.random.default_rng(7)
    return [rng.standard_normal(n) for _ in range(PERIODS)]


def _held(A, b, c, dac, thetas, extra=()):
    """y at the knots (and at ``extra`` offsets in each period) of ẋ = Ax + b u, u the DAC's hold program."""
    n, tau = len(b), dac.step
    x, ys, ys_extra = np.zeros(n), [], []

    def at(x, v, s, h):
        Maug = np.zeros((n + 2, n + 2))
        Maug[:n, :n], Maug[:n, n], Maug[n, n + 1] = A, b, 1.0
        return (scipy.linalg.expm(Maug * h) @ np.concatenate([x, [v, s]]))[:n]
    for theta in thetas:
        u = DacOutput.of(dac, theta)
        period = [c @ x]
        start = x.copy()
        for i in range(dac.steps_per_period):
            x = at(x, u.values[i], u.slopes[i], tau)
            period.append(c @ x)
        ys.append(np.array(period))
        xe = start
        for o in extra:             # from the period start, knot by knot to the offset's interval
            i = min(int(o // tau), dac.steps_per_period - 1)
            xe = start.copy()
            for j in range(i):
                xe = at(xe, u.values[j], u.slopes[j], tau)
            ys_extra.append(c @ at(xe, u.values[i], u.slopes[i], o - i * tau))
    return np.concatenate(ys), np.array(ys_extra)


def _me(path, dac, thetas, solver="auto", extra=None, **kw):
    plant = FmuPlant(str(path), dac, interface="me", solver=solver, **kw)
    try:
        traces = [plant.advance(k, DacOutput.of(dac, th), extra) for k, th in enumerate(thetas)]
        expo = plant.me.exponential
        stats = None if expo is None else dict(steps=expo.steps, fallbacks=expo.fallbacks, jacobians=expo.jacobians)
        return (np.concatenate([tr.y for tr in traces]),
                np.concatenate([tr.y_extra for tr in traces]) if extra is not None else None, stats)
    finally:
        plant.close()


@pytest.mark.parametrize("fmi, kind", [("2.0", "zoh"), ("2.0", "foh"), ("3.0", "foh")])
def test_a_linear_fmu_is_exact_one_step_per_knot(tmp_path, fmi, kind):
    dac = Dac(Basis(T, M, "real"), kind, L)
    thetas = _thetas(dac.basis.n_coeffs)
    extra = np.array([0.1, 1.234, 5.0])              # off the grid: the identification's sample times
    y, y_extra, stats = _me(build_plant_fmu(fmi, 2, tmp_path), dac, thetas, extra=extra)
    ref, ref_extra = _held(A_PAPER, B_PAPER, C_PAPER, dac, thetas, extra)
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(y - ref)) <= 1e-11 * scale and np.max(np.abs(y_extra - ref_extra)) <= 1e-11 * scale
    assert stats == dict(steps=PERIODS * L, fallbacks=0, jacobians=1)        # J once for an LTI model


def test_an_exported_linear_model_is_exact_and_cvode_is_not_needed(tmp_path):
    pytest.importorskip("pythonfmu3")
    states, A, b, out = LINEAR_MODELS["TwoMass"]
    dac = Dac(Basis(T, M, "real"), "zoh", L)
    thetas = _thetas(dac.basis.n_coeffs)
    path = build_linear("TwoMass", tmp_path)
    y, _, stats = _me(path, dac, thetas)
    c = np.eye(len(states))[out]
    ref, _ = _held(np.array(A), np.array(b), c, dac, thetas)
    assert np.max(np.abs(y - ref)) <= 1e-11 * np.max(np.abs(ref)) and stats["fallbacks"] == 0
    y_cvode, _, none = _me(path, dac, thetas, solver="bdf")
    assert none is None and np.max(np.abs(y_cvode - ref)) <= 1e-7 * np.max(np.abs(ref))    # CVODE at rtol 1e-10


def test_a_nonlinear_model_passes_the_check_or_goes_to_cvode_and_agrees_with_it(tmp_path):
    """A pendulum swinging far (sin): every accepted step passed the error test, the rest ran on CVODE, and the
    whole agrees with CVODE alone to the tolerances' scale."""
    pytest.importorskip("pythonfmu3")
    path = build_ode("SinPendulum", ["th", "om"], "return [x[1], -9.81 * math.sin(x[0]) - 0.5 * x[1] + u]", "x[0]",
                     tmp_path)
    dac = Dac(Basis(T, M, "real"), "foh", L)
    thetas = [3 * th for th in _thetas(dac.basis.n_coeffs)]
    y, _, stats = _me(path, dac, thetas, rtol=1e-8, atol=1e-10)
    y_cvode, _, _ = _me(path, dac, thetas, solver="bdf", rtol=1e-8, atol=1e-10)
    assert stats["fallbacks"] >= 1                  # one step per knot is not enough for this swing at 1e-8
    assert np.max(np.abs(y - y_cvode)) <= 1e-5 * np.max(np.abs(y_cvode))


def test_event_indicators_keep_cvode(tmp_path):
    """Roots of the event indicators need CVODE's root finding: no exponential steps for such an FMU."""
    pytest.importorskip("pythonfmu3")
    dac = Dac(Basis(T, M, "real"), "zoh", L)
    plant = FmuPlant(str(build_limited(tmp_path)), dac, interface="me")
    try:
        assert plant.me.exponential is None and plant.me.nz > 0
    finally:
        plant.close()


def test_the_c_batches_of_knots_are_the_python_steps(tmp_path):
    """Without outputs between knots the steps run in C batches (``cosim_me_knots``); an output inside the last
    interval sends the whole period through the Python steps: the knots' y agree to rounding."""
    dac = Dac(Basis(T, M, "real"), "foh", L)
    thetas = _thetas(dac.basis.n_coeffs)
    path = build_plant_fmu("2.0", 2, tmp_path)
    y_c, _, stats_c = _me(path, dac, thetas)
    y_py, _, stats_py = _me(path, dac, thetas, extra=np.array([T - dac.step / 2]))
    assert stats_c == stats_py
    assert np.max(np.abs(y_c - y_py)) <= 1e-14 * np.max(np.abs(y_py))


def test_a_discard_is_a_rejected_step_not_a_failure():
    """fmi2Discard at a step's end ("try a smaller step") rejects the step, in Python and in the C batches, as
    CVODE treats it; the next step goes on."""
    from types import SimpleNamespace

    from cosim.plant.me_exponential import KnotExponential
    from cosim.plant.native.me import MeKernel, kernel_library

    from .test_me_native import FakeFmu
    lib, reason = kernel_library()
    assert lib is not None, reason
    discard = set()                                    # the fake FMU's derivative call numbers that discard
    fmu = FakeFmu(derivative_status=lambda t, call: 2 if call in discard else 0)
    kernel = MeKernel(lib, fmu, False, 1, 0, 1, 2, completed=False)
    expo = KnotExponential(SimpleNamespace(kernel=kernel, n=1, plant=SimpleNamespace(rtol=1e-10, atol=1e-12)))
    x0 = np.zeros(1)
    expo.jacobian(0.0, x0, 1.0)                        # J and b: 2n + 2 = 4 calls
    f0 = expo.f(0.0, x0, 1.0)
    discard.add(fmu.calls + 1)
    assert expo.step(0.0, 0.1, x0, 1.0, 0.0, f0, False) is None and expo.rejected == 1     # its end discards
    x1, _, _ = expo.step(0.0, 0.1, x0, 1.0, 0.0, f0, False)                               # again: passes
    assert abs(x1[0] - (1 - np.exp(-0.1))) < 1e-12
    values, slopes = np.ones(4), np.zeros(4)
    discard.add(fmu.calls + 2)                         # the second knot's end in the batch below (f0 is given)
    k, why, x, f, u, ys = expo.knots(0, 4, 0.0, 0.1, values, slopes, x0, f0, 1.0, False)
    assert (k, why) == (1, 1) and kernel.d.status == 0 and abs(x[0] - x1[0]) < 1e-15
