"""An FMU's model description, read as the plant needs it: variables by name (with the closest names when
one is missing), FMI 3.0 array sizes, the continuous states, the interface ``cosim probe`` prints, and
whether a binary for this platform is inside."""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FmuSetupError

REAL_TYPES = ("Real", "Float64", "Float32")


def resolve_variable(md, name: str, what: str):
    """The variable called ``name``, or an error listing the closest names."""
    names = {v.name: v for v in md.modelVariables}
    if name in names:
        return names[name]
    close = difflib.get_close_matches(name, list(names), n=5, cutoff=0.4)
    raise FmuSetupError(f"{what}: {name!r} is not a variable of the FMU {md.modelName!r}; "
                        f"closest matches: {', '.join(close) if close else 'none'}")


def variable_size(md, var, overrides: dict[str, Any] | None = None) -> int:
    """Number of scalars of a (FMI 3.0 array) variable: the product of its dimensions."""
    size = 1
    by_vr = {v.valueReference: v for v in md.modelVariables}
    for dim in getattr(var, "dimensions", None) or []:
        if dim.start is not None:
            size *= int(dim.start)
        else:
            ref = dim.variable or by_vr.get(dim.valueReference)
            value = (overrides or {}).get(ref.name, ref.start)
            size *= int(np.prod(np.atleast_1d(np.asarray(str(value).split() if isinstance(value, str) else value,
                                                         dtype=float)).astype(int)))
    return size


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
    parameters: list[tuple[str, str, Any, str]]   # (name, type, start, causality)
    platforms: list[str]
    capabilities: dict[str, dict[str, Any]] = field(default_factory=dict)

    def lines(self) -> list[str]:
        out = [f"FMU          {self.path.name}: model {self.model_name!r}, FMI {self.fmi_version}, "
               f"exported by {self.generation_tool or 'an unnamed tool'}",
               f"interfaces   {', '.join(self.interfaces) or 'none'}",
               f"binaries     {', '.join(self.platforms) or 'none'}"]
        for kind, caps in self.capabilities.items():
            out.append(f"{kind:12s} " + ", ".join(f"{k}={v}" for k, v in caps.items()))
        fmt = lambda vs: ", ".join(f"{n} ({t})" for n, t in vs) or "none"  # noqa: E731
        out.append(f"inputs       {fmt(self.inputs)}")
        out.append(f"outputs      {fmt(self.outputs)}")
        out.append(f"states       {', '.join(self.states) if self.states else NO_STATES_HINT}")
        out.append(f"parameters   {len(self.parameters)}")
        for name, typ, start, causality in self.parameters:
            out.append(f"  {name} = {start} ({typ}{', ' + causality if causality != 'parameter' else ''})")
        return out


NO_STATES_HINT = ("none: the model description links no variable to a derivative (ModelStructure/"
                  "Derivatives), so the sensor cannot read x[k] by itself. Options: name the variables that "
                  "form the state with plant.states = [\"name\", ...] (they must determine the future "
                  "output: positions and velocities, integrator outputs); or use the FMU's Model Exchange "
                  "interface if it has one; or run the exact LTI model (plant.model = \"exact\") with "
                  "(A, b, c, d) in the config")


def describe(path: str | Path) -> FmuDescription:
    import fmpy
    from fmpy import read_model_description
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no FMU file at {path}")
    md = read_model_description(str(path))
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
    return FmuDescription(
        path=path, model_name=md.modelName, fmi_version=md.fmiVersion,
        generation_tool=md.generationTool or "", interfaces=list(caps),
        inputs=[(v.name, v.type) for v in md.modelVariables if v.causality == "input"],
        outputs=[(v.name, v.type) for v in md.modelVariables if v.causality == "output"],
        states=[v.name for v in discovered_states(md)], parameters=params,
        platforms=fmpy.supported_platforms(str(path)), capabilities=caps)


def check_binary(path: Path, md) -> None:
    import fmpy
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform in platforms:
        return
    here = fmpy.platform if md.fmiVersion.startswith("2") else fmpy.platform_tuple
    hint = (" It ships C sources: compile a binary for this platform first "
            "(e.g. fmpy.util.compile_platform_binary)." if "c-code" in platforms else "")
    raise FmuSetupError(f"the FMU {path.name} has no binary for this platform ({here}); it has: "
                        f"{', '.join(p for p in platforms if p != 'c-code') or 'none'}.{hint}")
