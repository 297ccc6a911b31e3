"""G, H identified from FMUs (cosim.plant.identify) against the closed form of lti.PeriodModel."""

import numpy as np
import pytest

from cosim.model.basis import Basis, sample_times
from cosim.config import ConfigError, resolve
from cosim.control.controller import ControlSettings, Controller
from cosim.model.dac import Dac
from cosim.plant.build import SATURATED_PLANT_DIR, build_fmu, build_plant_fmu
from cosim.plant.fmu import FmuPlant
from cosim.plant.identify import IdentifiedModel, NonlinearPlantWarning, identify
from cosim.loop import run
from cosim.model.lti import PeriodModel, StateSpace, paper_plant

T = 2 * np.pi
M = 3
TIMES = sample_times(T, 2 * M + 1, "open")
A3 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]]


def third_order():
    return StateSpace(A3, [0.0, 0.0, 1.0], [2.0, -1.0, 0.5], 0.25)


def third_order_params():
    p = {f"A[{i + 1},{j + 1}]": A3[i][j] for i in range(3) for j in range(3)}
    p.update({"b[3]": 1.0, "b[1]": 0.0, "b[2]": 0.0, "c[1]": 2.0, "c[2]": -1.0, "c[3]": 0.5, "d": 0.25})
    return p


CASES = [  # (fmi, interface, dac kind, nx, identification tolerance)
    ("2.0", "cs", "foh", 2, 1e-12), ("3.0", "cs", "zoh", 2, 1e-12),
    ("2.0", "me", "ideal", 2, 1e-8), ("3.0", "me", "ideal", 2, 1e-8), ("2.0", "cs", "foh", 3, 1e-12), ("3.0", "me", "ideal", 3, 1e-8),
]


@pytest.mark.parametrize("fmi,interface,kind,nx,tol", CASES)
def test_builtin_plant_identified_matches_closed_form(fmi, interface, kind, nx, tol, tmp_path_factory):
    dac = Dac(Basis(T, M, "complex"), kind, 28)
    known = paper_plant() if nx == 2 else third_order()
    path = build_plant_fmu(fmi, nx, tmp_path_factory.getbasetemp() / "id")
    plant = FmuPlant(path, dac, interface=interface, parameters={} if nx == 2 else third_order_params(),
                     rtol=1e-10, atol=1e-12)
    try:
        model = identify(plant, dac, TIMES, known=known)
    finally:
        plant.close()
    r = model.report
    assert r["linear"] and r["superposition"] < 1e-6 and r["scaling"] < 1e-6
    assert r["G_error"] < tol and r["H_error"] < tol and r["Gamma_T_error"] < tol, r
    ref = PeriodModel(known, Dac(Basis(T, M, "real"), kind, 28))
    assert np.allclose(model.G(TIMES), ref.G(TIMES), rtol=0, atol=tol * np.abs(ref.G(TIMES)).max() * 10)
    assert np.allclose(model.H(TIMES), ref.H(TIMES), rtol=0, atol=tol * np.abs(ref.H(TIMES)).max() * 10)
    assert r["state_method"].startswith("set" if interface == "me" else "reached")


def test_identified_model_stands_in_for_period_model(tmp_path_factory):
    dac = Dac(Basis(T, M, "complex"), "foh", 28)
    plant = FmuPlant(build_plant_fmu("2.0", 2, tmp_path_factory.getbasetemp() / "id"), dac)
    try:
        model = identify(plant, dac, TIMES)
    finally:
        plant.close()
    assert isinstance(model, IdentifiedModel) and model.plant is None
    settings = ControlSettings(method="l2", samples=5, grid="open")
    r = lambda t: np.sin(t)  # noqa: E731
    c_id = Controller(model, settings, r, 0)
    c_ss = Controller(PeriodModel(paper_plant(), dac), settings, r, 0)
    assert np.allclose(c_id.G, c_ss.G, atol=1e-12) and np.allclose(c_id.H, c_ss.H, atol=1e-12)
    x = np.array([0.3, -1.0])
    assert np.allclose(c_id.step(2, x), c_ss.step(2, x), atol=1e-9)
    with pytest.raises(ValueError, match="not identified"):
        model.G(np.array([0.123]))


def test_nonlinear_fmu_warns_with_measured_nonlinearity():
    dac = Dac(Basis(T, M, "complex"), "foh", 28)
    plant = FmuPlant(build_fmu(SATURATED_PLANT_DIR), dac, parameters={"umax": 0.5})
    try:
        with pytest.warns(NonlinearPlantWarning, match=r"is not linear: superposition residual \d\.\d\de-\d\d, "
                                                        r"scaling residual \d\.\d\de-\d\d"):
            model = identify(plant, dac, TIMES, known=paper_plant())
    finally:
        plant.close()
    r = model.report
    assert not r["linear"] and r["scaling"] > 1e-3
    assert r["H_error"] < 1e-9           # free responses do not pass the saturation
    linear = FmuPlant(build_fmu(SATURATED_PLANT_DIR), dac, parameters={"umax": 100.0})
    try:
        ok = identify(linear, dac, TIMES, known=paper_plant())
    finally:
        linear.close()
    assert ok.report["linear"] and ok.report["G_error"] < 1e-9 and ok.report["state_method"] == "set through start values"


def small(**over):
    base = {"sim.periods": 3, "basis.harmonics": M, "control.samples": 5, "sim.steps_per_period": 28,
            "channel.enabled": False,
            "reference.sin": [[1.0, 2.0]], "reference.cos": [[1.0, 1.0]]}
    base.update(over)
    return resolve(overrides=base)


def test_loop_model_source_identify_equals_config_for_builtin_plant():
    a = run(small(**{"plant.model_source": "config"}))
    b = run(small(**{"plant.model_source": "identify"}))
    assert a.verdict == b.verdict == "ok" and a.periods == 3
    assert np.allclose(np.array(a.theta), np.array(b.theta), atol=1e-8)


def test_loop_runs_saturated_fmu_with_identified_linearisation():
    path = str(build_fmu(SATURATED_PLANT_DIR))
    cfg = small(**{"plant.fmu": path, "plant.parameters.umax": 0.5, "control.method": "l2"})
    with pytest.warns(NonlinearPlantWarning, match="is not linear"):
        res = run(cfg)
    # |u| ≤ 0.5 cannot follow r: the loop runs all periods, and the verdict says it barely beats u = 0
    assert res.verdict == "poor" and res.periods == 3 and 0.9 < res.rms < 1.0


def test_config_keys():
    cfg = small(**{"plant.parameters.spring.c": 50, "plant.parameters.table": [[1, 2], [3, 4]],
                   "plant.states": ["a", "b"]})
    assert cfg.section("plant.parameters") == {"spring.c": 50.0, "table": [[1, 2], [3, 4]]}
    assert cfg["plant.states"] == ["a", "b"] and cfg["plant.model_source"] == "auto"
    with pytest.raises(ConfigError, match="plant.parameters.k"):
        small(**{"plant.parameters.k": "abc"})
    with pytest.raises(ConfigError, match="unknown configuration key 'plant.parameterz.k'"):
        small(**{"plant.parameterz.k": 1})
