"""Checks before the run on FMUs nobody here wrote: exploding exported solvers, static plants, hidden
memory, outputs that are parameters, parameter sizes (``cosim.plant.model_checks``, ``FmuPlant``)."""
import numpy as np
import pytest

from cosim.cli import main
from cosim.config import resolve
from cosim.loop import run
from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.plant.errors import FmuSetupError
from cosim.plant.fmu import FmuPlant
from cosim.plant.identify import identify

from .exported_fmus import export_pythonfmu3
from .test_third_party_fmu import MASS_DAMPER, PLANT3_SOURCE, TIMES, T, M, _gemseo_fmu


@pytest.fixture(scope="module")
def om(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("om-checks")
    return {name: _gemseo_fmu(f"{name}.fmu", tmp) for name in ("Mass_Damper", "add")}


def test_exploding_cs_solver_stops_the_run_before_any_file(om, tmp_path, capsys):
    """OpenModelica's Mass_Damper with its own parameters (c = 1e4: ω ≈ 100 rad/s) integrates with explicit
    Euler at the communication step; at τ = T/800 that diverges (|1 + λτ| ≈ 1.24)."""
    out = tmp_path / "run"
    code = main(["run", "--set", f"plant.fmu={om['Mass_Damper']}", "plant.input=f", "sim.periods=3",
                 "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    assert "verdict failed before the first period" in err
    assert "does not converge at the communication step" in err
    assert "sim.steps_per_period (e.g. to 8000)" in err and "plant.interface = 'me'" in err
    assert "is affine" not in err                      # the artefact's offset is not reported as a finding


def test_coarse_but_stable_cs_solver_is_a_warning(om):
    dac = Dac(Basis(T, M, "complex"), "foh", 400)
    plant = FmuPlant(om["Mass_Damper"], dac, interface="cs", input_name="f", output_name="y",
                     parameters=MASS_DAMPER)
    try:
        model = identify(plant, dac, TIMES, warn=False)
    finally:
        plant.close()
    r = model.report
    assert not r["stop"] and 1e-3 < r["step_dependence"] < 0.1     # measured 3.8e-3 (Euler at T/400)
    assert any("depends on the communication step" in c for c in r["checks"])


def test_exact_cs_plant_passes_the_step_check():
    """The project's own FMU integrates the FOH step exactly (expm): no step dependence."""
    cfg = resolve(overrides={"plant.model": "fmu", "plant.model_source": "identify", "basis.harmonics": M,
                             "control.samples": 4, "sim.steps_per_period": 20, "dac.kind": "zoh",
                             "sim.periods": 2, "reference.sin": [[1.0, 1.0]], "reference.cos": [[0.5, 2.0]]})
    res = run(cfg)
    r = res.extra["identification"]
    assert r["step_dependence"] < 1e-12 and not r["checks"] and not r["stop"]


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_static_plant_runs(om, interface):
    """add.fmu (OpenModelica, y = k1 u1 + k2 u2, no states): x is empty, and the loop runs."""
    cfg = resolve(overrides={"plant.fmu": str(om["add"]), "plant.input": "u1", "plant.interface": interface,
                             "dac.kind": "zoh", "basis.harmonics": M, "control.samples": 4,
                             "sim.steps_per_period": 20, "sim.periods": 4, "reference.sin": [[1.0, 1.0]],
                             "reference.cos": [[0.5, 2.0]]})
    res = run(cfg)
    assert res.verdict == "ok", res.message
    assert res.extra["identification"]["state_method"].startswith("none (a static plant")
    assert res.x_final.size == 0 and all(x.size == 0 for x in res.x)
    assert res.extra["control"]["rms"] < res.extra["control"]["open_loop_rms"]


def test_undeclared_states_are_found_as_memory(tmp_path):
    """The paper plant exported by PythonFMU3 without its derivative links (Co-Simulation only): the FMU
    declares no states but has them; the identification refuses it and says what to do."""
    source = (PLANT3_SOURCE.replace(", derivative=3", "").replace(", derivative=5", "")
              .replace("PaperPlant3(Fmi3SlaveBase, ModelExchange, CoSimulation)", "Hidden(Fmi3SlaveBase, CoSimulation)")
              .replace("    def get_continuous_state_derivatives(self):\n        self.der_x1, self.der_x2 = "
                       "self.f(self.x1, self.x2)\n        return [self.der_x1, self.der_x2]\n", ""))
    fmu = export_pythonfmu3(source, "Hidden", tmp_path)
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)
    plant = FmuPlant(fmu, dac, interface="cs")
    try:
        assert plant.n_states == 0
        with pytest.raises(FmuSetupError, match=r"declares no continuous states, but its output still moves.*"
                                                r"plant.states = \[\"name\""):
            identify(plant, dac, TIMES, warn=False)
    finally:
        plant.close()


def test_output_that_cannot_follow_the_input_is_refused(om):
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)
    with pytest.raises(FmuSetupError, match=r"plant.output = 'spring.c' is a .*parameter variable: it does not "
                                            r"follow the input.*choose an output \(y\)"):
        FmuPlant(om["Mass_Damper"], dac, interface="me", input_name="f", output_name="spring.c")


def test_parameter_values_are_counted_against_the_variable(om):
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)
    with pytest.raises(FmuSetupError, match=r"plant.parameters.spring.c: 2 values for Real; give 1 \(one number\)"):
        FmuPlant(om["Mass_Damper"], dac, interface="me", input_name="f", output_name="y",
                 parameters={"spring.c": [1.0, 2.0]})


def test_checks_come_in_the_order_a_user_fixes_them(om):
    """No input at all is said before what the DAC would need (ideal DAC on Co-Simulation)."""
    ramp = _gemseo_fmu("ramp.fmu", om["add"].parent)
    dac = Dac(Basis(T, M, "complex"), "ideal", 20)
    with pytest.raises(FmuSetupError, match="has no real input variable"):
        FmuPlant(ramp, dac, interface="cs", input_name="u", output_name="out")
    with pytest.raises(FmuSetupError, match="dac.kind = 'ideal' cannot drive"):
        FmuPlant(om["add"], dac, interface="cs", input_name="u1", output_name="y")


@pytest.fixture(scope="module")
def array_plant(tmp_path_factory):
    from tests.cli.test_probe_messages import ARRAY_PLANT_SOURCE
    return export_pythonfmu3(ARRAY_PLANT_SOURCE, "ArrayPlant3", tmp_path_factory.mktemp("array-checks"))


@pytest.mark.parametrize("sets, expected", [
    (["plant.input=w"], "plant.input = 'w' is an FMI 3.0 array of 2 values; the plant's input is one scalar"),
    (["plant.parameters.gains=[1.0, 2.0]"], "plant.parameters.gains: 2 values for Float64[3]; give 3"),
    (["plant.parameters.n=2", "plant.parameters.gains=[1.0, 2.0, 3.0]"], "gains: 3 values for Float64[2]; give 2"),
])
def test_size_problems_stop_the_run_before_any_file(array_plant, tmp_path, capsys, sets, expected):
    """ArrayPlant3 (PythonFMU3): a structural parameter n sizes the array parameter gains[n]; w[2] is an
    array input.  Sizes are checked against the model description (with n as set) before anything runs."""
    out = tmp_path / "run"
    code = main(["run", "--quiet", "--out", str(out), "--set", f"plant.fmu={array_plant}", "dac.kind=zoh",
                 "basis.harmonics=2", "control.samples=4", "sim.steps_per_period=20", "reference.sin=[[1.0,1.0]]",
                 "reference.cos=[[0.5,2.0]]", *sets])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists(), err
    assert expected in err and "Traceback" not in err


def test_built_in_plant_setup_errors_come_before_any_file(tmp_path, capsys):
    """The built-in FMU with the model from (A, b, c, d): its plant node is opened before the recording."""
    out = tmp_path / "run"
    code = main(["run", "--quiet", "--out", str(out), "--set", "plant.model=fmu", "plant.parameters.A[1,3]=1.0"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists() and "plant.parameters.A[1,3]" in err


def test_coupled_subsystem_is_marginally_stable_not_unstable(om):
    """MassSpringSubSystem1 (OpenModelica, one body of a coupled mass–spring chain, no damping), driven by
    the neighbour's position x2: its period map has |eig| = 1 to the integrator's accuracy — not unstable."""
    fmu = _gemseo_fmu("MassSpringSubSystem1.fmu", om["add"].parent)
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)
    plant = FmuPlant(fmu, dac, interface="me", input_name="x2", output_name="x1")
    try:
        model = identify(plant, dac, TIMES, warn=False)
    finally:
        plant.close()
    r = model.report
    assert r["linear"] and abs(r["rho_A_T"] - 1.0) < 1e-6 and not r["checks"] and not r["stop"]


def test_unstable_plant_is_warned_not_stopped():
    """The built-in FMU with a pole at +0.62 (A = [[0, 1], [1, −1]]): ρ(A_T) = e^{0.62 T} ≈ 49, confirmed by
    the refined probe (the FMU is exact), so it is the plant's own instability — a warning, and the run goes on."""
    cfg = resolve(overrides={"plant.model": "fmu", "plant.model_source": "identify", "plant.A": [[0.0, 1.0], [1.0, -1.0]],
                             "basis.harmonics": M, "control.samples": 4, "sim.steps_per_period": 20,
                             "dac.kind": "zoh", "sim.periods": 2, "reference.sin": [[1.0, 1.0]],
                             "reference.cos": [[0.5, 2.0]]})
    from cosim.plant.identify import PlantModelWarning
    with pytest.warns(PlantModelWarning, match="is unstable"):
        res = run(cfg)
    r = res.extra["identification"]
    assert not r["stop"] and r["step_dependence"] < 1e-12
    assert r["rho_A_T"] == pytest.approx(np.exp((np.sqrt(5) - 1) / 2 * T), rel=1e-6)
    assert any("is unstable" in c for c in r["checks"]) and res.verdict != "failed"


def test_the_fmu_logs_its_warnings_not_its_call_trace(om):
    """OpenModelica FMUs trace every FMI call (logFmi2Call) when logging is on; the plant asks only for the
    status categories, so a period is not paid for in log lines — and an error still reaches FmuError."""
    dac = Dac(Basis(T, M, "real"), "zoh", 20)
    plant = FmuPlant(om["Mass_Damper"], dac, interface="me", input_name="f", output_name="y",
                     parameters=MASS_DAMPER)
    try:
        from cosim.plant.interface import DacOutput
        plant.advance(0, DacOutput.of(dac, np.ones(2 * M + 1)))
        traced = [line for line in plant.log if "logFmi2Call" in line]
        assert len(traced) == 1 and "fmi2Instantiate" in traced[0], traced[:3]   # (logged before we can ask)
    finally:
        plant.close()
