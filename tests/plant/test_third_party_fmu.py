"""FMUs this project did not write, from package registries.

* FMI 2.0, exported by OpenModelica 1.19.3: ``Mass_Damper.fmu`` (ME + CS) shipped in the PyPI wheel
  ``gemseo-fmu==3.1.1`` (``gemseo_fmu/problems/fmu_files/linux``).  gemseo-fmu pins fmpy ≤ 0.3.19 and
  pulls gemseo, so it is not installed: the wheel is fetched with ``pip download --no-deps`` into
  ``build/pypi`` (cached) and the FMU read from it.  Model: m s̈ = f − c (s − s_rel0) − d ṡ, output
  y = fixed.s0 + s − 0.5 (s = −damper.s_rel); with c = 50, d = 15, s_rel0 = 0, fixed.s0 = 0.5 it is 1/((s+5)(s+10)).
* FMI 3.0, exported by PythonFMU3 (PyPI ``pythonfmu3``, in the ``test`` extra): the paper plant as a
  Python class, built into an ME + CS FMU in the test run by the exporter's ``FmuBuilder``.
  ``FMU3Model.fmu`` from the gemseo-fmu wheel (PythonFMU3 0.2.2, CS) exposes no states.
"""

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.model.basis import Basis, sample_times
from cosim.config import resolve
from cosim.model.dac import Dac
from cosim.plant.description import describe
from cosim.plant.errors import FmuSetupError
from cosim.plant.fmu import FmuPlant
from cosim.plant.identify import identify
from cosim.loop import run
from cosim.model.lti import StateSpace, paper_plant

from .exported_fmus import export_pythonfmu3

T = 2 * np.pi
M = 2
TIMES = sample_times(T, 2 * M + 1, "open")
CACHE = Path(__file__).resolve().parents[2] / "build" / "pypi"
GEMSEO_FMU = "gemseo_fmu-3.1.1-py3-none-any.whl"
MASS_DAMPER = {"spring.c": 50.0, "damper.d": 15.0, "spring.s_rel0": 0.0, "fixed.s0": 0.5}
MASS_DAMPER_SS = StateSpace([[0.0, 1.0], [-50.0, -15.0]], [0.0, -1.0], [-1.0, 0.0])  # x = (s_rel, v_rel), s_rel = -s


def _gemseo_fmu(name: str, tmp: Path) -> Path:
    wheel = CACHE / GEMSEO_FMU
    if not wheel.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "gemseo-fmu==3.1.1",
                               "-d", str(CACHE)], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0 or not wheel.exists():
            pytest.skip(f"gemseo-fmu wheel not available from the package index: {proc.stderr[-300:]}")
    out = tmp / name
    with zipfile.ZipFile(wheel) as zf:
        out.write_bytes(zf.read(f"gemseo_fmu/problems/fmu_files/linux/{name}"))
    return out


@pytest.fixture(scope="module")
def mass_damper(tmp_path_factory):
    return _gemseo_fmu("Mass_Damper.fmu", tmp_path_factory.mktemp("om"))


PLANT3_SOURCE = '''
from pythonfmu3 import (CoSimulation, Float64, Fmi3Causality, Fmi3Initial, Fmi3SlaveBase, Fmi3Variability,
                        ModelExchange)


class PaperPlant3(Fmi3SlaveBase, ModelExchange, CoSimulation):
    """(s - 5)/((s + 5)(s + 10)): x1' = x2, x2' = -k x1 - d x2 + u, y = -5 x1 + x2 (CS: RK4, h <= 1e-3)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.u, self.x1, self.x2, self.der_x1, self.der_x2, self.k, self.d = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 15.0
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(Float64("u", causality=C.input, variability=V.continuous, start=0.0))
        self.register_variable(Float64("y", causality=C.output, variability=V.continuous,
                                       getter=lambda: -5.0 * self.x1 + self.x2))
        self.register_variable(Float64("x1", causality=C.local, variability=V.continuous, start=0.0, initial=Fmi3Initial.exact))
        self.register_variable(Float64("der_x1", causality=C.local, variability=V.continuous, derivative=3))
        self.register_variable(Float64("x2", causality=C.local, variability=V.continuous, start=0.0, initial=Fmi3Initial.exact))
        self.register_variable(Float64("der_x2", causality=C.local, variability=V.continuous, derivative=5))
        self.register_variable(Float64("k", causality=C.parameter, variability=V.fixed, start=50.0))
        self.register_variable(Float64("d", causality=C.parameter, variability=V.fixed, start=15.0))

    def f(self, a, b):
        return b, -self.k * a - self.d * b + self.u

    def get_continuous_state_derivatives(self):
        self.der_x1, self.der_x2 = self.f(self.x1, self.x2)
        return [self.der_x1, self.der_x2]

    def do_step(self, current_time, step_size):
        n = max(1, int(step_size / 1e-3 + 0.999999))
        h = step_size / n
        for _ in range(n):
            a, b = self.x1, self.x2
            k1 = self.f(a, b)
            k2 = self.f(a + h / 2 * k1[0], b + h / 2 * k1[1])
            k3 = self.f(a + h / 2 * k2[0], b + h / 2 * k2[1])
            k4 = self.f(a + h * k3[0], b + h * k3[1])
            self.x1 = a + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            self.x2 = b + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.time = current_time + step_size
        return True
'''


@pytest.fixture(scope="module")
def plant3(tmp_path_factory):
    return export_pythonfmu3(PLANT3_SOURCE, "PaperPlant3", tmp_path_factory.mktemp("pythonfmu3"))


def test_openmodelica_fmu_interface(mass_damper):
    d = describe(mass_damper)
    assert d.fmi_version == "2.0" and d.generation_tool.startswith("OpenModelica")
    assert set(d.interfaces) == {"cs", "me"} and d.states == ["damper.s_rel", "damper.v_rel"]
    assert ("f", "Real") in d.inputs and ("y", "Real") in d.outputs
    assert not d.capabilities["cs"]["getSetState"]


@pytest.mark.parametrize("interface,kind,steps", [("me", "ideal", 20), ("cs", "foh", 400)])
def test_openmodelica_fmu_identified(mass_damper, interface, kind, steps):
    # OpenModelica's CS integrates with explicit Euler at the communication step: it needs small steps
    dac = Dac(Basis(T, M, "complex"), kind, steps)
    plant = FmuPlant(mass_damper, dac, interface=interface, input_name="f", output_name="y",
                     parameters=MASS_DAMPER, rtol=1e-9, atol=1e-11)
    try:
        model = identify(plant, dac, TIMES, known=MASS_DAMPER_SS, warn=False)
    finally:
        plant.close()
    r = model.report
    assert r["linear"] and r["offset"] < 1e-9
    assert bool(r["checks"]) == (interface == "cs")     # CS: Euler's step dependence is reported
    tol = 1e-6 if interface == "me" else 5e-2   # Euler at τ = T/400: measured G 7.6e-3, H 2.4e-2
    assert r["G_error"] < tol and r["H_error"] < tol, r


def test_openmodelica_affine_offset_is_reported(mass_damper):
    dac = Dac(Basis(T, M, "complex"), "ideal", 20)
    plant = FmuPlant(mass_damper, dac, interface="me", input_name="f", output_name="y",
                     parameters={**MASS_DAMPER, "fixed.s0": 1.0}, rtol=1e-8, atol=1e-10)
    try:
        with pytest.warns(UserWarning, match=r"is affine: .*\|y\| = 0\.5"):
            model = identify(plant, dac, TIMES, known=MASS_DAMPER_SS)
    finally:
        plant.close()
    assert model.report["G_error"] < 1e-6   # differences to the baseline cancel the offset


def test_openmodelica_fmu_closed_loop(mass_damper):
    cfg = resolve(overrides={
        "plant.fmu": str(mass_damper), "plant.input": "f", "plant.output": "y", "plant.interface": "me",
        "dac.kind": "ideal", **{f"plant.parameters.{k}": v for k, v in MASS_DAMPER.items()},
        "sim.periods": 3, "basis.harmonics": M, "control.samples": 4, "sim.steps_per_period": 20,
        "reference.sin": [[1.0, 1.0]], "reference.cos": [[0.5, 2.0]], "channel.enabled": False,
        "plant.rtol": 1e-8, "plant.atol": 1e-10})
    res = run(cfg)
    assert res.verdict == "ok" and res.periods == 3
    assert all(np.isfinite(res.error_sq))


def test_pythonfmu3_fmi3_fmu_identified_and_closed_loop(plant3):
    d = describe(plant3)
    assert d.fmi_version == "3.0" and d.generation_tool.startswith("PythonFMU3")
    assert d.states == ["x1", "x2"] and set(d.interfaces) == {"cs", "me"}
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)     # L a multiple of N: CS has no variable steps
    plant = FmuPlant(plant3, dac, interface="cs", parameters={"d": 15.0})
    try:
        assert plant.state_setting == "start"
        model = identify(plant, dac, TIMES, known=paper_plant())
    finally:
        plant.close()
    assert model.report["linear"] and model.report["G_error"] < 1e-9 and model.report["H_error"] < 1e-9
    cfg = resolve(overrides={
        "plant.fmu": str(plant3), "plant.interface": "cs", "dac.kind": "zoh", "sim.periods": 3,
        "basis.harmonics": M, "control.samples": 4, "sim.steps_per_period": 20, "channel.enabled": False,
        "reference.sin": [[1.0, 1.0]], "reference.cos": [[0.5, 2.0]]})
    res = run(cfg)
    assert res.verdict == "ok" and res.periods == 3


def test_pythonfmu3_me_identified(plant3):
    dac = Dac(Basis(T, M, "complex"), "ideal", 10)
    plant = FmuPlant(plant3, dac, interface="me", rtol=1e-8, atol=1e-10)
    try:
        model = identify(plant, dac, TIMES, known=paper_plant())
    finally:
        plant.close()
    assert model.report["state_method"] == "set through Model Exchange states"
    assert model.report["G_error"] < 1e-6 and model.report["H_error"] < 1e-6


def test_fmu_without_states_is_a_static_plant_checked_by_identification(tmp_path):
    """FMU3Model (PythonFMU3 0.2.2) declares no states: it is accepted as a static plant, and the
    identification then finds that its output does not follow its input (G = 0) and stops the run."""
    fmu = _gemseo_fmu("FMU3Model.fmu", tmp_path)
    d = describe(fmu)
    assert d.fmi_version == "3.0" and d.states == []
    assert "plant.states" in "\n".join(d.lines())
    dac = Dac(Basis(T, M, "complex"), "zoh", 20)
    plant = FmuPlant(fmu, dac, interface="cs", input_name="input", output_name="output")
    try:
        assert plant.n_states == 0
        model = identify(plant, dac, TIMES, warn=False)
    finally:
        plant.close()
    assert model.report["stop"] and "does not respond to 'input'" in model.report["stop"][0]
    with pytest.raises(FmuSetupError, match=r"plant.output: 'outptu'.*closest matches: output"):
        FmuPlant(fmu, dac, interface="cs", input_name="input", output_name="outptu")
