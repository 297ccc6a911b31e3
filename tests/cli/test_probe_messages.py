"""What ``cosim`` tells a user about FMUs: array sizes and structural parameters in ``cosim probe``, one
message (never a traceback) for a bad FMU or a value it refuses, warnings as one line, case-only typos
in variable names, and the dynamic keys in ``cosim keys``.

The FMUs are third-party: an FMI 3.0 plant with arrays and a structural parameter exported in the test
run by PythonFMU3 (PyPI ``pythonfmu3``), and the OpenModelica ``Mass_Damper.fmu`` and PythonFMU3
``FMU3Model.fmu`` of the gemseo-fmu wheel; the broken ones are made from them as a user gets them
(a text file, a cut-off download, a zip without a model description, a hand-renamed FMU).
"""
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.plant.description import describe
from tests.plant.exported_fmus import export_pythonfmu3
from tests.plant.test_third_party_fmu import _gemseo_fmu

ARRAY_PLANT_SOURCE = '''
import numpy as np
from pythonfmu3 import (CoSimulation, Dimension, Float64, Fmi3Causality, Fmi3Initial, Fmi3SlaveBase,
                        Fmi3Variability, UInt64)


class ArrayPlant3(Fmi3SlaveBase, CoSimulation):
    """x0' = x1, x1' = -50 x0 - 15 x1 - cubic x0^3 + u, y = -5 x0 + x1 + y0 (RK4, h <= 0.01), with FMI 3.0
    arrays: the state x[2], an input w[2] and gains[n], sized by the structural parameter n (1..4 only)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.u, self.n, self.y0, self.cubic = 0.0, 0.0, 3, 0.0, 0.0
        self.gains, self.w, self.x, self.der_x = np.array([1.0, 2.0, 3.0]), np.zeros(2), np.zeros(2), np.zeros(2)
        C, V = Fmi3Causality, Fmi3Variability

        def array(name):  # own setters: pythonfmu3's default calls np.reshape(newshape=), gone in numpy 2
            return lambda v: setattr(self, name, np.array(v, dtype=float))
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(UInt64("n", causality=C.structuralParameter, variability=V.fixed, start=3,
                                      setter=self._set_n))                                  # valueReference 1
        self.register_variable(Float64("gains", causality=C.parameter, variability=V.fixed,
                                       dimensions=[Dimension(valueReference="1")], setter=array("gains")))
        self.register_variable(Float64("y0", causality=C.parameter, variability=V.fixed, start=0.0))
        self.register_variable(Float64("cubic", causality=C.parameter, variability=V.fixed, start=0.0))
        self.register_variable(Float64("u", causality=C.input, variability=V.continuous, start=0.0))
        self.register_variable(Float64("w", causality=C.input, variability=V.continuous,
                                       dimensions=[Dimension(start="2")], setter=array("w")))
        self.register_variable(Float64("y", causality=C.output, variability=V.continuous,
                                       getter=lambda: float(-5.0 * self.x[0] + self.x[1] + self.y0)))
        self.register_variable(Float64("x", causality=C.local, variability=V.continuous, initial=Fmi3Initial.exact,
                                       dimensions=[Dimension(start="2")], setter=array("x")))  # valueReference 8
        # derivative as a list: pythonfmu3 writes every attribute of an array variable as a list
        self.register_variable(Float64("der_x", causality=C.local, variability=V.continuous, derivative=[8],
                                       dimensions=[Dimension(start="2")]))

    def _set_n(self, n):
        if not 1 <= int(n) <= 4:
            raise ValueError(f"n = {n} is out of range: this plant takes 1 to 4 gains")
        self.n = int(n)
        self.gains = np.resize(self.gains, self.n)

    def f(self, x):
        return np.array([x[1], -50.0 * x[0] - 15.0 * x[1] - self.cubic * x[0] ** 3 + self.u])

    def do_step(self, current_time, step_size):
        steps = max(1, int(step_size / 1e-2 + 0.999999))
        h = step_size / steps
        for _ in range(steps):
            k1 = self.f(self.x)
            k2 = self.f(self.x + h / 2 * k1)
            k3 = self.f(self.x + h / 2 * k2)
            k4 = self.f(self.x + h * k3)
            self.x = self.x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.time = current_time + step_size
        return True
'''

# small and on the CS grid: N = 5, L = 20 (a multiple of N: the FMU has no variable steps), ZOH (FMI 3.0 CS)
SMALL = ["basis.harmonics=2", "control.samples=4", "sim.steps_per_period=20", "dac.kind=zoh",
         "reference.sin=[[1.0,1.0]]", "reference.cos=[[0.5,2.0]]"]


@pytest.fixture(scope="module")
def array_plant(tmp_path_factory):
    return export_pythonfmu3(ARRAY_PLANT_SOURCE, "ArrayPlant3", tmp_path_factory.mktemp("arrayplant3"))


@pytest.fixture(scope="module")
def gemseo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gemseo")
    return {name: _gemseo_fmu(name, tmp) for name in ("Mass_Damper.fmu", "FMU3Model.fmu")}


def _cosim(*args) -> subprocess.CompletedProcess:
    """``cosim ARGS`` as a user runs it.  A PythonFMU3 FMU that raised inside an FMI call can crash the
    interpreter that embeds it when its instance is garbage-collected, so failing FMUs run in their own process."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True,
                          timeout=300, env=env, cwd=Path(__file__).resolve().parents[2])


def _no_traceback(text: str):
    assert "Traceback" not in text and not re.search(r'File ".*", line \d+', text), text


# -- 1. arrays and structural parameters ---------------------------------------------------------------
def test_probe_shows_array_sizes_and_structural_parameters(array_plant, capsys):
    assert main(["probe", str(array_plant)]) == 0
    out = capsys.readouterr().out
    assert "inputs       u (Float64), w (Float64[2])" in out
    assert "states       x (Float64[2])" in out
    assert "  gains = [1, 2, 3] (Float64[n=3])" in out          # sized by the structural parameter n
    assert "parameters   3" in out                                # gains, y0, cubic; n is listed apart
    assert re.search(r"^structural   1 structural parameter \(set by plant\.parameters\.NAME in Configuration "
                     r"Mode, before initialisation", out, re.MULTILINE), out
    assert "  n = 3 (UInt64, structural; sizes gains)" in out


def test_probe_shows_a_third_party_array_output(gemseo, capsys):
    assert main(["probe", str(gemseo["FMU3Model.fmu"])]) == 0
    assert "outputs      output (Float64), vector (Float64[5])" in capsys.readouterr().out


def test_probe_identify_takes_the_scalar_output_not_an_array(gemseo, capsys):
    # FMU3Model: outputs `output` and the array `vector`: the plant output can only be `output`
    rc = main(["probe", str(gemseo["FMU3Model.fmu"]), "--identify", "--set", *SMALL, "plant.input=input"])
    captured = capsys.readouterr()
    # a static plant as far as its description goes; identified, its output does not follow the input
    assert rc == 1 and "plant.output" not in captured.err, captured.err
    assert "UNFIT" in captured.out and "'output' of 'FMU3Model' does not respond to 'input'" in captured.out


def test_description_sizes_follow_the_structural_parameter(array_plant):
    from fmpy import read_model_description
    from cosim.plant.description import variable_dimensions, variable_size
    md = read_model_description(str(array_plant))
    gains = next(v for v in md.modelVariables if v.name == "gains")
    assert variable_dimensions(md, gains) == [(3, "n")]
    assert variable_size(md, gains, {"n": 2.0}) == 2
    assert describe(array_plant).sized_by == {"n": ["gains"]}


# -- 2. one message, no traceback -------------------------------------------------------------------------
def test_refused_structural_parameter_is_one_message(array_plant):
    proc = _cosim("probe", array_plant, "--identify", "--set", *SMALL, "plant.parameters.n=10")
    err = proc.stderr
    _no_traceback(err)
    assert proc.returncode == 1, err
    assert err.startswith("cosim probe: the FMU 'ArrayPlant3' failed while it was instantiated, configured")
    assert "fmi3SetUInt64 returned" in err and "n = 10 is out of range" in err       # function and FMU log
    assert "plant.parameters.n = 10.0 (structural parameter, set in Configuration Mode, start 3)" in err
    assert "what to do:" in err


def test_fmi_failure_in_any_command_is_one_message_exit_1(array_plant):
    # the same refusal in a HIL plant node, which has no handling of its own: main reports the FmuError
    proc = _cosim("node", "plant", "--listen", "127.0.0.1:0", "--state-to", "127.0.0.1:9", "--insecure",
                  "--set", *SMALL, f"plant.fmu={array_plant}", "plant.model_source=config", "plant.parameters.n=0")
    _no_traceback(proc.stderr)
    assert proc.returncode == 1 and proc.stderr.startswith("cosim: fmi3SetUInt64 returned"), proc.stderr
    assert "hint: setting n = 0" in proc.stderr and "READY" not in proc.stdout


def _bad_fmus(tmp: Path, gemseo) -> dict[str, tuple[Path, str]]:
    src = gemseo["Mass_Damper.fmu"]
    text = tmp / "notes.fmu"
    text.write_text("not an FMU\n")
    cut = tmp / "cut.fmu"
    cut.write_bytes(src.read_bytes()[:100_000])                  # a download that stopped early
    no_md = tmp / "no_md.fmu"
    with zipfile.ZipFile(no_md, "w") as zf:
        zf.writestr("model.mo", "model M end M;")
    bad_xml = tmp / "bad_xml.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad_xml, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, data[: len(data) // 2] if info.filename == "modelDescription.xml" else data)
    renamed = tmp / "renamed.fmu"                               # modelIdentifier edited, binary not renamed
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(renamed, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                data = data.replace(b'modelIdentifier="Mass_Damper"', b'modelIdentifier="MassDamper"')
            zout.writestr(info, data)
    return {"text": (text, "is not an FMU: it is not a zip archive"),
            "cut": (cut, "is not an FMU: it is not a zip archive"),
            "no_md": (no_md, "has no modelDescription.xml at its top level (it holds model.mo)"),
            "bad_xml": (bad_xml, "fmpy cannot read its modelDescription.xml (XMLSyntaxError"),
            "renamed": (renamed, "has no binaries/linux64/MassDamper.so"),
            "missing": (tmp / "nowhere.fmu", "nowhere.fmu: check the path")}


@pytest.mark.parametrize("case", ["text", "cut", "no_md", "bad_xml", "missing"])
@pytest.mark.parametrize("identify", [False, True])
def test_bad_file_is_one_message_exit_2(gemseo, tmp_path, capsys, case, identify):
    path, words = _bad_fmus(tmp_path, gemseo)[case]
    rc = main(["probe", str(path)] + (["--identify", "--set", "plant.input=f"] if identify else []))
    captured = capsys.readouterr()
    _no_traceback(captured.err)
    assert rc == 2 and captured.err.startswith("cosim probe: ") and words in captured.err, captured.err
    assert str(path) in captured.err and len(captured.err.strip().splitlines()) == 1


def test_hand_renamed_fmu_is_one_message_exit_2(gemseo, tmp_path, capsys):
    import fmpy
    if fmpy.platform != "linux64":
        pytest.skip("the OpenModelica FMU has a linux64 binary only")
    path, words = _bad_fmus(tmp_path, gemseo)["renamed"]
    rc = main(["probe", str(path), "--identify", "--set", *SMALL, "plant.input=f", "plant.interface=me",
               "dac.kind=ideal"])
    err = capsys.readouterr().err
    _no_traceback(err)
    assert rc == 2 and words in err and "modelIdentifier 'MassDamper'" in err and "export it again" in err, err


# -- 3. warnings as one line ----------------------------------------------------------------------------
def test_warnings_print_as_one_clean_line(array_plant, tmp_path):
    # in a process of its own: pytest records warnings instead of printing them
    proc = _cosim("run", "--quiet", "--no-rerun", "--out", tmp_path / "r", "--set", *SMALL, "sim.periods=2",
                  f"plant.fmu={array_plant}", "plant.parameters.y0=0.5", "plant.parameters.cubic=50",
                  "channel.enabled=false")
    err = proc.stderr
    assert proc.returncode == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert any(line.startswith("warning: plant FMU 'ArrayPlant3' is affine") for line in lines), err
    assert any(line.startswith("warning: plant FMU 'ArrayPlant3' is not linear") for line in lines), err
    assert all(line.startswith("warning: ") for line in lines), err     # no file:line, no source line
    assert "NonlinearPlantWarning" not in err and "identify.py" not in err


def test_warning_format_is_restored_after_main(capsys):
    import warnings
    before = warnings.showwarning
    assert main(["keys"]) == 0
    assert warnings.showwarning is before


def test_probe_prints_each_identification_warning_once(array_plant, capsys):
    assert main(["probe", str(array_plant), "--identify", "--set", *SMALL, "plant.parameters.y0=0.5"]) == 0
    captured = capsys.readouterr()
    both = captured.out + captured.err
    assert both.count("is affine") == 1 and "warning: plant FMU 'ArrayPlant3' is affine" in captured.out
    assert "NonlinearPlantWarning" not in both


# -- 4. names that differ only in case --------------------------------------------------------------------
def test_case_only_typo_names_the_variable(gemseo, capsys):
    rc = main(["probe", str(gemseo["Mass_Damper.fmu"]), "--identify", "--set", *SMALL, "plant.input=f",
               "plant.output=Y", "plant.interface=me", "dac.kind=ideal"])
    err = capsys.readouterr().err
    assert rc == 2 and "plant.output: 'Y' is not a variable" in err
    assert "closest matches: y (names are case-sensitive)" in err, err


def test_case_only_typo_of_a_parameter_lists_other_matches_too(gemseo, capsys):
    rc = main(["probe", str(gemseo["Mass_Damper.fmu"]), "--identify", "--set", *SMALL, "plant.input=f",
               "plant.interface=me", "dac.kind=ideal", "plant.parameters.Spring.C=50"])
    err = capsys.readouterr().err
    assert rc == 2 and "closest matches: spring.c (names are case-sensitive), spring." in err, err


def test_case_only_typo_of_a_longer_name(gemseo):
    from cosim.model.basis import Basis
    from cosim.model.dac import Dac
    from cosim.plant.errors import FmuSetupError
    from cosim.plant.fmu import FmuPlant
    dac = Dac(Basis(6.283185307179586, 2, "complex"), "zoh", 20)
    with pytest.raises(FmuSetupError, match=r"'OUTPUT'.*closest matches: output \(names are case-sensitive\)"):
        FmuPlant(gemseo["FMU3Model.fmu"], dac, interface="cs", input_name="input", output_name="OUTPUT",
                 states=["output"])


# -- 5. cosim keys documents the dynamic keys ------------------------------------------------------------
def test_keys_documents_parameters_arrays_structural_and_states(capsys):
    assert main(["keys"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^plant\.fmu\s+\"\"\s+FMU file", out, re.MULTILINE)           # the table is still there
    tail = out[out.index("plant.parameters.NAME"):]
    for words in ("--set plant.parameters.spring.c=50", "[plant.parameters]", '"damper.d" = 15.0',
                  "gains = [1.0, 2.0, 3.0]", "row-major", "structural", "Configuration Mode",
                  "plant.states", "cosim probe"):
        assert words in tail, words
