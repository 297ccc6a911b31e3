"""Co-Simulation periods stepped in C (``cosim.plant.native``) are the Python path's periods, to the bit."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.plant.build import build_plant_fmu
from cosim.plant.errors import FmuError
from cosim.plant.fmu import FmuPlant
from cosim.plant.interface import DacOutput

from .exported_fmus import export_pythonfmu3
from .test_third_party_fmu import MASS_DAMPER, PLANT3_SOURCE, _gemseo_fmu

T, M, L = 2 * np.pi, 3, 28
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("native")
    return {"2.0": build_plant_fmu("2.0", 2, tmp), "3.0": build_plant_fmu("3.0", 2, tmp),
            "om": _gemseo_fmu("Mass_Damper.fmu", tmp), "pythonfmu3": export_pythonfmu3(PLANT3_SOURCE, "PaperPlant3", tmp)}


def _periods(path, kind, stepping, **kw):
    dac = Dac(Basis(T, M, "real"), kind, L)
    rng = np.random.default_rng(1)
    plant = FmuPlant(path, dac, interface="cs", stepping=stepping, **kw)
    try:
        ys = [plant.advance(k, DacOutput.of(dac, rng.standard_normal(2 * M + 1))).y for k in range(3)]
        return np.concatenate(ys), plant.state(), plant.stepping
    finally:
        plant.close()


@pytest.mark.parametrize("name, kind, kw", [
    ("2.0", "foh", {}), ("2.0", "zoh", {}), ("3.0", "zoh", {}),
    ("om", "foh", dict(input_name="f", output_name="y", parameters=MASS_DAMPER)),   # OpenModelica, FMI 2.0
    ("pythonfmu3", "zoh", {}),                                                       # PythonFMU3, FMI 3.0
])
def test_c_periods_are_the_python_periods_to_the_bit(fmus, name, kind, kw):
    y_c, x_c, how_c = _periods(fmus[name], kind, "auto", **kw)
    y_py, x_py, how_py = _periods(fmus[name], kind, "python", **kw)
    assert how_c.startswith("C (") and how_py == "Python (plant.stepping = 'python')"
    assert np.array_equal(y_c, y_py) and np.array_equal(x_c, x_py)


@pytest.mark.parametrize("interface", ["cs", "me"])
@pytest.mark.parametrize("stepping", ["auto", "python"])
def test_a_failing_call_in_the_c_loop_names_the_function_period_and_step(fmus, stepping, interface):
    """Also inside CVODE's right-hand side in C (Model Exchange): the same FmuError as from Python."""
    dac = Dac(Basis(T, M, "real"), "foh", L)
    plant = FmuPlant(fmus["2.0"], dac, interface=interface, stepping=stepping)
    try:
        plant.advance(0, DacOutput.of(dac, np.zeros(2 * M + 1)))
        bad = DacOutput.of(dac, np.zeros(2 * M + 1))
        bad.values[3] = np.nan                        # the FMU rejects non-finite inputs
        with pytest.raises(FmuError) as err:
            plant.advance(1, bad)
        e = err.value
        assert (e.function, e.status, e.k) == ("fmi2SetReal", "error", 1)
        assert "fmi2SetReal" in "".join(e.log)
        if stepping == "auto" and interface == "cs":
            assert f"at communication step 3 of {L}" in str(e)
    finally:
        plant.close()


@pytest.mark.parametrize("interface, kernel", [("cs", "the C stepping kernel"), ("me", "the C right-hand side")])
def test_without_a_compiler_the_python_path_steps_and_says_why(fmus, interface, kernel):
    code = ("import numpy as np\nfrom cosim.model.basis import Basis\nfrom cosim.model.dac import Dac\n"
            "from cosim.plant.fmu import FmuPlant\n"
            f"p = FmuPlant({str(fmus['2.0'])!r}, Dac(Basis(6.28, 3, 'real'), 'foh', 28), interface={interface!r})\n"
            "print(p.stepping)\np.close()\n")
    env = {**os.environ, "CC": "/nonexistent/cc", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"Python ({kernel} is unavailable: C compiler '/nonexistent/cc'")


def test_identification_on_the_grid_steps_in_c_and_gives_the_same_model(fmus):
    """The controller's samples on the communication grid (L = 28 = 4·7, N = 7, open grid): the probes run
    in C and identify the same G, H, A_T as from Python, to the bit."""
    from cosim.model.basis import sample_times
    from cosim.plant.identify import identify
    models = {}
    for stepping in ("auto", "python"):
        dac = Dac(Basis(T, M, "complex"), "foh", L)
        plant = FmuPlant(fmus["2.0"], dac, stepping=stepping)
        try:
            models[stepping] = identify(plant, dac, sample_times(T, 2 * M + 1, "open"), warn=False)
        finally:
            plant.close()
    a, b = models["auto"], models["python"]
    assert np.array_equal(a.A_T, b.A_T) and np.array_equal(a.G(a.times), b.G(b.times))
    assert np.array_equal(a.H(a.times), b.H(b.times))
