"""The general FMU plant adapter (cosim.plant.fmu): names, parameters, states, errors, log."""

import zipfile

import numpy as np
import pytest

from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.plant.build import SATURATED_PLANT_DIR, build_fmu, build_plant_fmu
from cosim.plant.description import describe
from cosim.plant.errors import FmuError, FmuSetupError
from cosim.plant.fmu import FmuPlant
from cosim.plant.interface import DacOutput
from cosim.model.lti import PeriodModel, paper_plant

T = 2 * np.pi


@pytest.fixture(scope="module")
def dac():
    return Dac(Basis(T, 3, "real"), "foh", 28)


@pytest.fixture(scope="module")
def fmu2(tmp_path_factory):
    return build_plant_fmu("2.0", 2, tmp_path_factory.mktemp("adapter"))


def test_missing_variable_names_closest_matches(fmu2, dac):
    with pytest.raises(FmuSetupError, match=r"plant.output: 'yy'.*closest matches: y"):
        FmuPlant(fmu2, dac, output_name="yy")
    with pytest.raises(FmuSetupError, match=r"plant.parameters.A\[2,3\]: 'A\[2,3\]'.*closest matches: A\[2,2\], A\[2,1\]"):
        FmuPlant(fmu2, dac, parameters={"A[2,3]": 1.0})
    with pytest.raises(FmuSetupError, match="has causality 'output', not 'input'"):
        FmuPlant(fmu2, dac, input_name="y")


def test_no_binary_for_this_platform(fmu2, dac, tmp_path):
    stripped = tmp_path / "nobinary.fmu"
    with zipfile.ZipFile(fmu2) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    with pytest.raises(FmuSetupError, match=r"no binary for this platform \(linux64\).*C sources"):
        FmuPlant(stripped, dac)


def test_parameters_by_name_and_states_from_config(fmu2, dac):
    plant = FmuPlant(fmu2, dac, parameters={"x0[1]": 0.25, "x0[2]": -1.0, "c[1]": 2.0},
                     states=["x[2]", "x[1]"])
    try:
        assert np.allclose(plant.state(), [-1.0, 0.25])   # the sensor reads the named variables in order
    finally:
        plant.close()


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_advance_extra_times_match_closed_form(fmu2, dac, interface):
    plant = FmuPlant(fmu2, dac, interface=interface, rtol=1e-10, atol=1e-12)
    theta = np.array([0.3, -0.2, 0.5, 0.1, 0.0, -0.4, 0.2])
    times = np.array([0.1, 1.0, T / 3, T])   # off the communication grid (except T)
    try:
        tr = plant.advance(0, DacOutput.of(dac, theta), extra_times=times)
        ref = PeriodModel(paper_plant(), dac)
        assert np.allclose(tr.y_extra, ref.G(times) @ theta, rtol=1e-7, atol=1e-9)
        assert np.allclose(tr.y, ref.G(dac.knot_times) @ theta, rtol=1e-7, atol=1e-9)
        assert np.allclose(plant.state(), ref.Gamma_T @ theta, rtol=1e-7, atol=1e-10)
    finally:
        plant.close()


def test_reset_and_state_setting(fmu2, dac):
    me = FmuPlant(fmu2, dac, interface="me")
    cs = FmuPlant(fmu2, dac, interface="cs")
    try:
        assert me.state_setting == "me" and cs.state_setting is None   # x[i] are initial="calculated"
        me.reset(np.array([1.0, -2.0]))
        assert np.allclose(me.state(), [1.0, -2.0])
        cs.advance(0, DacOutput.of(dac, np.ones(7)))
        cs.reset()                                    # FMU state restored (canGetAndSetFMUstate)
        assert np.allclose(cs.state(), 0.0)
        cs.advance(0, DacOutput.of(dac, np.ones(7)))  # time restarts at 0
    finally:
        me.close()
        cs.close()


def test_fmu_error_at_period_k_keeps_the_log(fmu2, dac):
    plant = FmuPlant(fmu2, dac)
    try:
        plant.advance(0, DacOutput.of(dac, np.zeros(7)))
        bad = DacOutput.of(dac, np.zeros(7))
        bad.values[3] = np.nan                        # the FMU rejects non-finite inputs
        with pytest.raises(FmuError) as err:
            plant.advance(1, bad)
        e = err.value
        assert e.k == 1 and e.status == "error" and e.function == "fmi2SetReal"
        assert e.log and "fmi2SetReal" in "".join(e.log)
        assert "at period k=1" in str(e) and "FMU log:" in str(e)
    finally:
        plant.close()


def test_cs_foh_needs_input_derivatives(dac, tmp_path):
    fmu3 = build_plant_fmu("3.0", 2, tmp_path)
    with pytest.raises(FmuSetupError, match="FMI 3.0 Co-Simulation has no input derivatives.*plant.interface = 'me'") as e:
        FmuPlant(fmu3, dac, interface="cs")
    assert "canInterpolateInputs" not in str(e.value)     # the FMI 2.0 flag is not the FMI 3.0 reason
    with pytest.raises(FmuSetupError):
        FmuPlant(fmu3, dac, interface="cs")


def test_describe_lists_interface(fmu2):
    d = describe(fmu2)
    assert d.fmi_version == "2.0" and set(d.interfaces) == {"cs", "me"}
    assert ("u", "Real") in d.inputs and d.states == ["x[1]", "x[2]"]
    assert d.capabilities["cs"]["inputDerivatives"] and d.capabilities["cs"]["getSetState"]
    text = "\n".join(d.lines())
    assert "states       x[1], x[2]" in text and "A[2,1] = -50.0" in text


def test_saturated_plant_builds_from_sources(dac):
    path = build_fmu(SATURATED_PLANT_DIR)
    assert path == build_fmu(SATURATED_PLANT_DIR)     # cached
    plant = FmuPlant(path, dac, parameters={"umax": 0.1})
    try:
        assert plant.state_setting == "start"
        tr = plant.advance(0, DacOutput.of(dac, np.array([10.0, 0, 0, 0, 0, 0, 0])))
        # constant input 10/√T saturates at 0.1: x1 → 0.1/50
        assert abs(plant.state()[0] - 0.1 / 50) < 1e-6 and np.all(np.isfinite(tr.y))
    finally:
        plant.close()


@pytest.mark.parametrize("kind", ["ideal", "zoh", "foh"])
@pytest.mark.parametrize("switch", [0, 9, 28])
def test_me_switch_to_the_arrived_command_matches_the_exact_map(fmu2, kind, switch):
    """θ̂[k] takes over at knot ``switch`` (0: the whole period, L = 28: none of it, the pre-arrival command
    plays throughout); Model Exchange against the exact map of the same DAC output."""
    from cosim.plant.exact import ExactPlant
    dac = Dac(Basis(T, 3, "real"), kind, 28)
    theta = np.array([0.3, -0.2, 0.5, 0.1, 0.0, -0.4, 0.2])
    pre = np.array([-0.5, 0.4, 0.0, 0.3, -0.1, 0.0, 0.6])
    u = DacOutput.switched(dac, theta, switch, pre)
    exact = ExactPlant(paper_plant(), dac, np.zeros(2))
    plant = FmuPlant(fmu2, dac, interface="me", rtol=1e-10, atol=1e-12)
    try:
        y_me, y_ex = plant.advance(0, u).y, exact.advance(0, u).y
        assert np.max(np.abs(y_me - y_ex)) < 1e-7 * max(1.0, np.max(np.abs(y_ex)))
        assert np.allclose(plant.state(), exact.state(), rtol=1e-7, atol=1e-10)
    finally:
        plant.close()
