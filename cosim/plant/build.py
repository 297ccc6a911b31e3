"""Build the project's linear SISO plant FMU from the C sources in ``fmus/linear_plant``.

The plant is ``xdot = A x + b u``, ``y = c^T x + d u`` with state dimension ``nx`` fixed at build
time. Co-Simulation steps are exact for inputs held (FMI 2.0/3.0) or ramped with an order-1 input
derivative (FMI 2.0 only):  ``x(t+h) = e^{Ah} x + G0 u + G1 udot``, from one matrix exponential
of the augmented matrix ``[[A, b, 0], [0, 0, 1], [0, 0, 0]] h``.

Variables (same names and value references in FMI 2.0 and 3.0, all scalar; FMI 3.0 adds
``time`` at vr 0)::

    vr 1           u            input
    vr 2           y            output,  y = c^T x + d u
    vr 3 .. 2+n    x[i]         outputs and continuous states
    vr 3+n ..      der(x[i])    state derivatives
    then           A[i,j] (row-major), b[i], c[i], d, x0[i]   fixed parameters

Built FMUs are cached under a name that carries a hash of everything that goes into them.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

import numpy as np

from .errors import FmuBuildError

REPO = Path(__file__).resolve().parents[2]
SOURCE_DIR = REPO / "fmus" / "linear_plant"
DEFAULT_OUT_DIR = REPO / "build" / "fmus"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-fvisibility=hidden")
LDLIBS = ("-lm",)

_COMMON_SOURCES = ("plant.h", "plant.c")
_API_SOURCE = {"2.0": "fmi2_plant.c", "3.0": "fmi3_plant.c"}
_MODEL_IDENTIFIER = {"2.0": "LinearPlant", "3.0": "LinearPlant3"}

ALPHA, BETA = 5.0, 10.0


def value_references(nx: int) -> dict[str, int]:
    """Variable name -> value reference, the layout of ``fmus/linear_plant/plant.h``."""
    vr = {"time": 0, "u": 1, "y": 2}
    vr.update({f"x[{i + 1}]": 3 + i for i in range(nx)})
    vr.update({f"der(x[{i + 1}])": 3 + nx + i for i in range(nx)})
    base = 3 + 2 * nx
    vr.update({f"A[{i + 1},{j + 1}]": base + i * nx + j for i in range(nx) for j in range(nx)})
    base += nx * nx
    vr.update({f"b[{i + 1}]": base + i for i in range(nx)})
    vr.update({f"c[{i + 1}]": base + nx + i for i in range(nx)})
    vr["d"] = base + 2 * nx
    vr.update({f"x0[{i + 1}]": base + 2 * nx + 1 + i for i in range(nx)})
    return vr


def default_parameters(nx: int) -> dict[str, np.ndarray | float]:
    """Start values compiled into the FMU (``plant_defaults`` in plant.c).

    nx = 2: the paper's plant (s - alpha)/((s + alpha)(s + beta)) with alpha=5, beta=10;
    other nx: a chain of unit lags 1/(s+1)^nx.
    """
    if nx == 2:
        A = np.array([[0.0, 1.0], [-ALPHA * BETA, -ALPHA - BETA]])
        c = np.array([-ALPHA, 1.0])
    else:
        A = -np.eye(nx) + np.eye(nx, k=1)
        c = np.eye(nx)[0]
    return {"A": A, "b": np.eye(nx)[-1], "c": c, "d": 0.0, "x0": np.zeros(nx)}


def build_plant_fmu(fmi_version: str = "2.0", nx: int = 2, out_dir: Path | None = None,
                    force: bool = False) -> Path:
    """Compile the plant for ``fmi_version`` ("2.0" or "3.0") and ``nx`` states; return the .fmu path.

    An FMU with the same inputs (sources, version, nx, compiler, flags) is reused unless ``force``.
    """
    if fmi_version not in _API_SOURCE:
        raise FmuBuildError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    if not isinstance(nx, int) or isinstance(nx, bool) or nx < 1:
        raise FmuBuildError(f"nx must be a positive integer, got {nx!r}")
    compiler = _find_compiler()
    sources = [SOURCE_DIR / name for name in (*_COMMON_SOURCES, _API_SOURCE[fmi_version])]

    digest = hashlib.sha256()
    for path in (*sources, Path(__file__).resolve()):  # this file writes the modelDescription
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    digest.update(repr((fmi_version, nx, compiler, CFLAGS, LDLIBS)).encode())
    key = digest.hexdigest()
    guid = "{" + str(uuid.UUID(hex=key[:32])) + "}"

    model_id = _MODEL_IDENTIFIER[fmi_version]
    out_dir = Path(out_dir) if out_dir is not None else DEFAULT_OUT_DIR
    fmu_path = out_dir / f"{model_id}_fmi{fmi_version[0]}_nx{nx}_{key[:12]}.fmu"
    if fmu_path.exists() and not force:
        return fmu_path

    import fmpy  # platform names as the importer expects them

    platform_dir = fmpy.platform if fmi_version == "2.0" else fmpy.platform_tuple
    library = f"{model_id}{fmpy.sharedLibraryExtension}"
    xml = (_model_description_2 if fmi_version == "2.0" else _model_description_3)(nx, guid, model_id)

    defines = {"PLANT_NX": nx, "PLANT_GUID": f'"{guid}"'}
    return _compile_and_zip(compiler, sources, SOURCE_DIR, defines, xml, library, platform_dir, fmu_path,
                            "the plant FMU")


def _compile_and_zip(compiler: list[str], sources: list[Path], source_dir: Path, defines: dict, xml: str,
                     library: str, platform_dir: str, fmu_path: Path, label: str) -> Path:
    """Compile ``sources`` into ``library`` and zip it with ``xml`` and the sources as ``fmu_path``.

    The zip is written next to its target and renamed, so readers never see a half-written FMU.
    """
    headers = _fmi_headers()
    fmu_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        lib_path = Path(tmp) / library
        cmd = [*compiler, *CFLAGS, *(f"-D{k}={v}" for k, v in defines.items()), f"-I{headers}",
               f"-I{source_dir}", *(str(p) for p in sources if p.suffix == ".c"), "-o", str(lib_path), *LDLIBS]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise FmuBuildError(f"compiling {label} failed (exit {proc.returncode}):\n"
                                f"$ {shlex.join(cmd)}\n{proc.stderr}")
        fd, tmp_zip = tempfile.mkstemp(dir=fmu_path.parent, prefix=fmu_path.stem, suffix=".part")
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_zip, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", xml)
                zf.write(lib_path, f"binaries/{platform_dir}/{library}")
                for src in sorted(set(sources) | set(source_dir.glob("*.h"))):
                    zf.write(src, f"sources/{src.name}")
            os.replace(tmp_zip, fmu_path)
        except BaseException:
            Path(tmp_zip).unlink(missing_ok=True)
            raise
    return fmu_path


def _find_compiler() -> list[str]:
    """``$CC`` (may carry arguments, e.g. "ccache gcc") or else cc / gcc from PATH, resolved."""
    cc = os.environ.get("CC")
    candidates = [shlex.split(cc)] if cc else [["cc"], ["gcc"]]
    for cmd in candidates:
        if cmd and (path := shutil.which(cmd[0])):
            return [path, *cmd[1:]]
    tried = f"$CC={cc!r} is not an executable on PATH" if cc else "neither cc nor gcc is on PATH"
    raise FmuBuildError(f"no C compiler found ({tried}): set $CC or install gcc, e.g. `apt-get install gcc`")


def _fmi_headers() -> Path:
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise FmuBuildError(f"FMI headers not found in {path}: reinstall fmpy (pip install fmpy)")
    return path


# ---- modelDescription.xml -------------------------------------------------------------------

def _parameter_starts(nx: int) -> list[tuple[str, float]]:
    p = default_parameters(nx)
    starts = [(f"A[{i + 1},{j + 1}]", p["A"][i, j]) for i in range(nx) for j in range(nx)]
    starts += [(f"b[{i + 1}]", p["b"][i]) for i in range(nx)]
    starts += [(f"c[{i + 1}]", p["c"][i]) for i in range(nx)]
    starts += [("d", p["d"])]
    starts += [(f"x0[{i + 1}]", p["x0"][i]) for i in range(nx)]
    return [(name, float(v)) for name, v in starts]


def _description(nx: int) -> str:
    plant = "paper plant (s-5)/((s+5)(s+10))" if nx == 2 else f"default 1/(s+1)^{nx}"
    return f"linear SISO plant xdot = A x + b u, y = c^T x + d u, nx = {nx}; {plant}"


_LOG_CATEGORIES = """  <LogCategories>
    <Category name="logStatusError" description="errors: always logged"/>
    <Category name="logStatusWarning" description="warnings: always logged"/>
    <Category name="logCache" description="debug: step matrices recomputed in doStep"/>
  </LogCategories>
"""


def _model_description_2(nx: int, guid: str, model_id: str) -> str:
    """FMI 2.0: ModelVariables index == value reference (u is index 1)."""
    vr = value_references(nx)
    states = [vr[f"x[{i + 1}]"] for i in range(nx)]
    knowns = " ".join(str(k) for k in [vr["u"], *states])
    fixed = " ".join(["fixed"] * (nx + 1))
    var = []
    var.append('    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous" '
               'description="plant input"><Real start="0"/></ScalarVariable>')
    var.append('    <ScalarVariable name="y" valueReference="2" causality="output" variability="continuous" '
               'initial="calculated" description="y = c^T x + d u"><Real/></ScalarVariable>')
    for i in range(nx):
        var.append(f'    <ScalarVariable name="x[{i + 1}]" valueReference="{states[i]}" causality="output" '
                   f'variability="continuous" initial="calculated" description="state"><Real/></ScalarVariable>')
    for i in range(nx):
        var.append(f'    <ScalarVariable name="der(x[{i + 1}])" valueReference="{vr[f"der(x[{i + 1}])"]}" '
                   f'causality="local" variability="continuous" initial="calculated">'
                   f'<Real derivative="{states[i]}"/></ScalarVariable>')
    for name, start in _parameter_starts(nx):
        var.append(f'    <ScalarVariable name="{name}" valueReference="{vr[name]}" causality="parameter" '
                   f'variability="fixed" initial="exact"><Real start="{start!r}"/></ScalarVariable>')
    outputs = [f'      <Unknown index="2" dependencies="{knowns}" dependenciesKind="{fixed}"/>']
    outputs += [f'      <Unknown index="{s}" dependencies="{s}" dependenciesKind="constant"/>' for s in states]
    derivs = [f'      <Unknown index="{vr[f"der(x[{i + 1}])"]}" dependencies="{knowns}" dependenciesKind="{fixed}"/>'
              for i in range(nx)]
    initial = [f'      <Unknown index="{k}"/>' for k in [2, *states, *(vr[f"der(x[{i + 1}])"] for i in range(nx))]]
    caps = 'canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="true"'
    nl = "\n"
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{model_id}" guid="{guid}"
  description="{_description(nx)}" generationTool="cosim.plant.build"
  variableNamingConvention="structured" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="{model_id}" completedIntegratorStepNotNeeded="true" {caps}/>
  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="true" maxOutputDerivativeOrder="1" {caps}/>
{_LOG_CATEGORIES}  <DefaultExperiment startTime="0" stopTime="{2 * np.pi!r}"/>
  <ModelVariables>
{nl.join(var)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{nl.join(outputs)}
    </Outputs>
    <Derivatives>
{nl.join(derivs)}
    </Derivatives>
    <InitialUnknowns>
{nl.join(initial)}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def _model_description_3(nx: int, guid: str, model_id: str) -> str:
    """FMI 3.0: scalar Float64 variables (same names and value references as FMI 2.0)."""
    vr = value_references(nx)
    states = [vr[f"x[{i + 1}]"] for i in range(nx)]
    ders = [vr[f"der(x[{i + 1}])"] for i in range(nx)]
    knowns = " ".join(str(k) for k in [vr["u"], *states])
    fixed = " ".join(["fixed"] * (nx + 1))
    var = ['    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>',
           '    <Float64 name="u" valueReference="1" causality="input" variability="continuous" start="0" '
           'description="plant input (held over each step)"/>',
           '    <Float64 name="y" valueReference="2" causality="output" variability="continuous" '
           'initial="calculated" description="y = c^T x + d u"/>']
    var += [f'    <Float64 name="x[{i + 1}]" valueReference="{states[i]}" causality="output" '
            f'variability="continuous" initial="calculated" description="state"/>' for i in range(nx)]
    var += [f'    <Float64 name="der(x[{i + 1}])" valueReference="{ders[i]}" causality="local" '
            f'variability="continuous" initial="calculated" derivative="{states[i]}"/>' for i in range(nx)]
    var += [f'    <Float64 name="{name}" valueReference="{vr[name]}" causality="parameter" variability="fixed" '
            f'initial="exact" start="{start!r}"/>' for name, start in _parameter_starts(nx)]
    structure = [f'    <Output valueReference="2" dependencies="{knowns}" dependenciesKind="{fixed}"/>']
    structure += [f'    <Output valueReference="{s}" dependencies="{s}" dependenciesKind="constant"/>' for s in states]
    structure += [f'    <ContinuousStateDerivative valueReference="{d}" dependencies="{knowns}" '
                  f'dependenciesKind="{fixed}"/>' for d in ders]
    structure += [f'    <InitialUnknown valueReference="{k}"/>' for k in [2, *states, *ders]]
    caps = 'canGetAndSetFMUState="true" canSerializeFMUState="true" providesDirectionalDerivatives="true"'
    nl = "\n"
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="{model_id}" instantiationToken="{guid}"
  description="{_description(nx)}" generationTool="cosim.plant.build"
  variableNamingConvention="structured">
  <ModelExchange modelIdentifier="{model_id}" needsCompletedIntegratorStep="false" {caps}/>
  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"
    hasEventMode="true" {caps}/>
{_LOG_CATEGORIES}  <DefaultExperiment startTime="0" stopTime="{2 * np.pi!r}"/>
  <ModelVariables>
{nl.join(var)}
  </ModelVariables>
  <ModelStructure>
{nl.join(structure)}
  </ModelStructure>
</fmiModelDescription>
"""



# ---- any FMU from a source directory ------------------------------------------------------------

SATURATED_PLANT_DIR = REPO / "fmus" / "saturated_plant"


def build_fmu(source_dir: Path, out_dir: Path | None = None, force: bool = False,
              defines: dict[str, str] | None = None) -> Path:
    """Compile every ``*.c`` in ``source_dir`` against fmpy's FMI headers and zip it with the
    directory's ``modelDescription.xml`` (``{GUID}`` in it is replaced by a hash of the inputs).

    FMI version and model identifier are read from the model description; built FMUs are cached
    like ``build_plant_fmu``'s.  Example: ``build_fmu(SATURATED_PLANT_DIR)``.
    """
    import xml.etree.ElementTree as ET

    source_dir = Path(source_dir)
    template = source_dir / "modelDescription.xml"
    if not template.is_file():
        raise FmuBuildError(f"{source_dir}: no modelDescription.xml")
    sources = sorted(source_dir.glob("*.c"))
    if not sources:
        raise FmuBuildError(f"{source_dir}: no C sources (*.c)")
    compiler = _find_compiler()
    defines = dict(defines or {})
    digest = hashlib.sha256()
    for path in (template, *sorted(source_dir.glob("*.h")), *sources):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    digest.update(repr((compiler, CFLAGS, LDLIBS, sorted(defines.items()))).encode())
    key = digest.hexdigest()
    guid = "{" + str(uuid.UUID(hex=key[:32])) + "}"
    xml = template.read_text().replace("{GUID}", guid)
    root = ET.fromstring(xml.encode())
    version = root.get("fmiVersion", "")
    kinds = [e for e in root if e.tag in ("CoSimulation", "ModelExchange")]
    ids = {e.get("modelIdentifier") for e in kinds}
    if not kinds or len(ids) != 1:
        raise FmuBuildError(f"{template}: expected CoSimulation/ModelExchange with one modelIdentifier, got {ids}")
    model_id = ids.pop()
    out_dir = Path(out_dir) if out_dir is not None else DEFAULT_OUT_DIR
    fmu_path = out_dir / f"{model_id}_fmi{version[:1]}_{key[:12]}.fmu"
    if fmu_path.exists() and not force:
        return fmu_path

    import fmpy
    platform_dir = fmpy.platform if version.startswith("2") else fmpy.platform_tuple
    library = f"{model_id}{fmpy.sharedLibraryExtension}"
    return _compile_and_zip(compiler, sources, source_dir, defines, xml, library, platform_dir, fmu_path,
                            source_dir.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.plant.build", description=__doc__.splitlines()[0])
    parser.add_argument("--fmi", choices=sorted(_API_SOURCE), default="2.0", help="FMI version (default 2.0)")
    parser.add_argument("--nx", type=int, default=2, help="state dimension (default 2)")
    parser.add_argument("--out", type=Path, default=None, help=f"output directory (default {DEFAULT_OUT_DIR})")
    parser.add_argument("--force", action="store_true", help="rebuild even if a cached FMU exists")
    args = parser.parse_args(argv)
    try:
        print(build_plant_fmu(args.fmi, args.nx, args.out, args.force))
    except FmuBuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
