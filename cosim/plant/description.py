"""An FMU's model description, read as the plant needs it: variables by name (with the closest names when
one is missing), FMI 3.0 array sizes, the continuous states, the interface ``cosim probe`` prints, and
whether a binary for this platform is inside.  ``read_description`` turns a file that is not a readable
FMU into one ``FmuSetupError`` naming the file."""
from __future__ import annotations

import difflib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FmuSetupError

REAL_TYPES = ("Real", "Float64", "Float32")


def read_description(path: str | Path):
    """fmpy's model description of the FMU at ``path``, or an ``FmuSetupError`` saying why the file is not one."""
    from fmpy import read_model_description
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise FmuSetupError(f"{path} is not an FMU: it is not a zip archive (an .fmu file is a zip with "
                            "modelDescription.xml and binaries); check the path, or export or download the FMU "
                            "again if the file was cut short")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as e:
        raise FmuSetupError(f"{path} is a damaged zip archive ({e}); export or download the FMU again") from None
    if "modelDescription.xml" not in names:
        raise FmuSetupError(f"{path} is not an FMU: the zip archive has no modelDescription.xml at its top level "
                            f"(it holds {', '.join(names[:5]) or 'nothing'}{', ...' if len(names) > 5 else ''}); "
                            "export the model as an FMU (FMI 2.0 or 3.0)")
    try:
        return read_model_description(str(path))
    except Exception as e:  # noqa: BLE001 - fmpy reports XML, schema and version problems as bare Exception,
        # ValidationError, lxml's XMLSyntaxError or zlib errors; each means the same to the user
        detail = " ".join(str(e).split())
        raise FmuSetupError(f"{path}: fmpy cannot read its modelDescription.xml ({type(e).__name__}: "
                            f"{detail[:400]}{' ...' if len(detail) > 400 else ''}); cosim reads FMI 2.0 and 3.0 "
                            f"FMUs: export the FMU again, or ask its vendor for a valid one (`fmpy validate {path}` "
                            "lists every problem)") from None


def resolve_variable(md, name: str, what: str):
    """The variable called ``name``, or an error listing the closest names (case-insensitively, since
    a name that differs only in case is the likeliest typo and difflib scores it low for short names)."""
    names = {v.name: v for v in md.modelVariables}
    if name in names:
        return names[name]
    by_lower: dict[str, list[str]] = {}
    for n in names:
        by_lower.setdefault(n.lower(), []).append(n)
    case_only = by_lower.get(name.lower(), [])
    close = [n for low in difflib.get_close_matches(name.lower(), list(by_lower), n=5, cutoff=0.4)
             for n in by_lower[low] if n not in case_only]
    listed = ([f"{', '.join(case_only)} (names are case-sensitive)"] if case_only else []) + close
    raise FmuSetupError(f"{what}: {name!r} is not a variable of the FMU {md.modelName!r}; "
                        f"closest matches: {', '.join(listed[:5]) if listed else 'none'}")


def variable_dimensions(md, var, overrides: dict[str, Any] | None = None) -> list[tuple[int, str | None]]:
    """The dimensions of an FMI 3.0 array variable (none for a scalar): (size, the structural parameter
    that sets it, or None for a fixed ``start``); ``overrides`` are values set instead of start values."""
    by_vr = {v.valueReference: v for v in md.modelVariables}
    dims: list[tuple[int, str | None]] = []
    for dim in getattr(var, "dimensions", None) or []:
        if dim.start is not None:
            dims.append((int(dim.start), None))
            continue
        ref = dim.variable or by_vr.get(dim.valueReference)
        if ref is None:
            raise FmuSetupError(f"{var.name}: a dimension refers to valueReference {dim.valueReference}, which no "
                                f"variable of the FMU {md.modelName!r} has; the FMU is inconsistent (export it again)")
        value = (overrides or {}).get(ref.name, ref.start)
        if value is None:
            raise FmuSetupError(f"{var.name}: its size is the value of {ref.name!r}, which has no start value; "
                                f"set plant.parameters.{ref.name}")
        size = np.prod(np.atleast_1d(np.asarray(str(value).split() if isinstance(value, str) else value,
                                                dtype=float)).astype(int))
        dims.append((int(size), ref.name))
    return dims


def variable_size(md, var, overrides: dict[str, Any] | None = None) -> int:
    """Number of scalars of a (FMI 3.0 array) variable: the product of its dimensions."""
    return int(np.prod([size for size, _ in variable_dimensions(md, var, overrides)], dtype=int))


def discovered_states(md) -> list:
    """Continuous states: the variables that the model description links to a derivative."""
    return [d.variable.derivative for d in md.derivatives if d.variable.derivative is not None]


@dataclass
class FmuDescription:
    """What ``cosim probe`` prints: the FMU's interface and capabilities."""

    path: Path
    model_name: str
    fmi_version: str
    generation_tool: str
    interfaces: list[str]
    inputs: list[tuple[str, str]]          # (name, type)
    outputs: list[tuple[str, str]]
    states: list[str]
    parameters: list[tuple[str, str, Any, str]]   # (name, type, start, causality), structural ones too
    platforms: list[str]
    capabilities: dict[str, dict[str, Any]] = field(default_factory=dict)
    arrays: dict[str, str] = field(default_factory=dict)          # FMI 3.0 array name → "Float64[3]", "Float64[n=3]"
    sized_by: dict[str, list[str]] = field(default_factory=dict)  # structural parameter → the arrays it sizes

    def typed(self, name: str, typ: str) -> str:
        """The type as printed: with the dimensions for an FMI 3.0 array."""
        return self.arrays.get(name, typ)

    def lines(self) -> list[str]:
        out = [f"FMU          {self.path.name}: model {self.model_name!r}, FMI {self.fmi_version}, "
               f"exported by {self.generation_tool or 'an unnamed tool'}",
               f"interfaces   {', '.join(self.interfaces) or 'none'}",
               f"binaries     {', '.join(self.platforms) or 'none'}"]
        for kind, caps in self.capabilities.items():
            out.append(f"{kind:12s} " + ", ".join(f"{k}={v}" for k, v in caps.items()))
        fmt = lambda vs: ", ".join(f"{n} ({self.typed(n, t)})" for n, t in vs) or "none"  # noqa: E731
        out.append(f"inputs       {fmt(self.inputs)}")
        out.append(f"outputs      {fmt(self.outputs)}")
        states = ", ".join(f"{n} ({self.arrays[n]})" if n in self.arrays else n for n in self.states)
        out.append(f"states       {states or NO_STATES_HINT}")
        plain = [p for p in self.parameters if p[3] != "structuralParameter"]
        structural = [p for p in self.parameters if p[3] == "structuralParameter"]
        out.append(f"parameters   {len(plain)}")
        for name, typ, start, causality in plain:
            out.append(f"  {name} = {self._start(name, start)} ({self.typed(name, typ)}"
                       f"{', ' + causality if causality != 'parameter' else ''})")
        if structural:
            many = len(structural) > 1
            out.append(f"structural   {len(structural)} structural parameter{'s' * many} (set by plant.parameters."
                       f"NAME in Configuration Mode, before initialisation; the arrays sized by "
                       f"{'them' if many else 'it'} follow the value)")
            for name, typ, start, _ in structural:
                sizes = f"; sizes {', '.join(self.sized_by[name])}" if self.sized_by.get(name) else ""
                out.append(f"  {name} = {self._start(name, start)} ({self.typed(name, typ)}, structural{sizes})")
        return out

    def _start(self, name: str, start) -> str:
        # fmpy keeps an array's start as the XML text "1 2 3"; show it as the list plant.parameters takes
        if name in self.arrays and isinstance(start, str):
            return "[" + ", ".join(start.split()) + "]"
        return str(start)


#: what to do when the sensor cannot read the state by itself
STATES_OPTIONS = ("Options: name the variables that form the state with plant.states = [\"name\", ...] (they "
                  "must determine the future output: positions and velocities, integrator outputs); or use the "
                  "FMU's Model Exchange interface if it has one; or run the exact LTI model (plant.model = "
                  "\"exact\") with (A, b, c, d) in the config")
NO_STATES_HINT = ("none: the model description links no variable to a derivative (ModelStructure/"
                  "Derivatives). A static plant (y from this period's input alone) runs as it is; one with "
                  "memory cannot, since the sensor cannot read x[k]. " + STATES_OPTIONS)


def _array_types(md) -> tuple[dict[str, str], dict[str, list[str]]]:
    """Each FMI 3.0 array variable's type with its dimensions, and the arrays each structural parameter sizes."""
    arrays: dict[str, str] = {}
    sized_by: dict[str, list[str]] = {}
    for v in md.modelVariables:
        if not getattr(v, "dimensions", None):
            continue
        try:
            dims = variable_dimensions(md, v)
        except (FmuSetupError, ValueError):  # a size without a usable start value: print the variable anyway
            dims = [("?", None)] * len(v.dimensions)
        for _, ref in dims:
            if ref is not None and v.name not in sized_by.setdefault(ref, []):
                sized_by[ref].append(v.name)
        labels = [str(size) if ref is None else f"{ref}={size}" for size, ref in dims]
        arrays[v.name] = f"{v.type}[{','.join(labels)}]"
    return arrays, sized_by


def describe(path: str | Path) -> FmuDescription:
    import fmpy
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no FMU file at {path}: check the path (give the .fmu file itself)")
    md = read_description(path)
    caps = {}
    for kind, desc in (("cs", md.coSimulation), ("me", md.modelExchange)):
        if desc is None:
            continue
        c = {"modelIdentifier": desc.modelIdentifier,
             "getSetState": bool(desc.canGetAndSetFMUstate),
             "directionalDerivatives": bool(desc.providesDirectionalDerivative),
             "needsExecutionTool": bool(desc.needsExecutionTool)}
        if kind == "cs":
            c["inputDerivatives"] = bool(desc.canInterpolateInputs) and not md.fmiVersion.startswith("3")
            c["variableStep"] = bool(desc.canHandleVariableCommunicationStepSize)
        else:
            c["eventIndicators"] = int(md.numberOfEventIndicators or 0)
        caps[kind] = c
    params = [(v.name, v.type, v.start, v.causality) for v in md.modelVariables
              if v.causality in ("parameter", "structuralParameter")]
    arrays, sized_by = _array_types(md)
    return FmuDescription(
        path=path, model_name=md.modelName, fmi_version=md.fmiVersion,
        generation_tool=md.generationTool or "", interfaces=list(caps),
        inputs=[(v.name, v.type) for v in md.modelVariables if v.causality == "input"],
        outputs=[(v.name, v.type) for v in md.modelVariables if v.causality == "output"],
        states=[v.name for v in discovered_states(md)], parameters=params,
        platforms=fmpy.supported_platforms(str(path)), capabilities=caps, arrays=arrays, sized_by=sized_by)


def check_binary(path: Path, md) -> None:
    """The FMU has a binary for this platform, named after each interface's modelIdentifier (else fmpy
    fails later with a bare exception)."""
    import fmpy
    platforms = fmpy.supported_platforms(str(path))
    here = fmpy.platform if md.fmiVersion.startswith("2") else fmpy.platform_tuple
    if fmpy.platform not in platforms:
        hint = (" It ships C sources: compile a binary for this platform first "
                "(e.g. fmpy.util.compile_platform_binary)." if "c-code" in platforms else "")
        raise FmuSetupError(f"the FMU {path.name} has no binary for this platform ({here}); it has: "
                            f"{', '.join(p for p in platforms if p != 'c-code') or 'none'}.{hint}")
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    folder = f"binaries/{here}/"
    for kind, desc in (("Co-Simulation", md.coSimulation), ("Model Exchange", md.modelExchange)):
        if desc is not None and f"{folder}{desc.modelIdentifier}{fmpy.sharedLibraryExtension}" not in names:
            found = sorted(n[len(folder):] for n in names if n.startswith(folder) and n != folder)
            raise FmuSetupError(f"the FMU {path.name} declares {kind} with modelIdentifier "
                                f"{desc.modelIdentifier!r}, but has no {folder}{desc.modelIdentifier}"
                                f"{fmpy.sharedLibraryExtension} (in {folder}: {', '.join(found[:5]) or 'nothing'}"
                                f"{', ...' if len(found) > 5 else ''}); the FMU was renamed or repacked by hand: "
                                "export it again from its tool")
