"""``cosim probe FILE.fmu``: the FMU's interface and, with ``--identify``, the model identified from it.

    cosim probe FILE.fmu [--identify] [--set key=value ...]

Prints FMI version, Co-Simulation / Model Exchange, inputs, outputs, continuous states, parameters
(FMI 3.0 arrays with their sizes, structural parameters apart) and capabilities (input derivatives,
FMU state get/set, variable steps).  ``--identify`` probes the FMU through the DAC path of the
configuration (``plant.input``, ``plant.output``, ``plant.interface``, ``dac.kind``, ``basis.*``,
``sim.*``, ``plant.parameters.*``) and prints the identified G, H, A_T and their quality (linearity
residuals, offset).

A file that is not a usable FMU or a setting it cannot take ends with one message and exit code 2; an
FMI call that fails while the FMU is set up or probed, with the FMU's log and exit code 1.
"""
from __future__ import annotations

import argparse
import sys


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("probe", help="print an FMU's interface; --identify: its identified model")
    p.add_argument("fmu", help="the .fmu file")
    p.add_argument("--identify", action="store_true",
                   help="identify G, H from the FMU through the configured DAC and report their quality")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", action="extend",
                   help="config overrides for --identify, e.g. plant.input=f plant.output=y plant.interface=me")
    p.set_defaults(func=cmd_probe)
    return p


def cmd_probe(args) -> int:
    from ..plant.errors import FmuError, FmuSetupError
    try:
        return _probe(args)
    except (FileNotFoundError, FmuSetupError) as e:
        print(f"cosim probe: {e}", file=sys.stderr)
        return 2
    except FmuError as e:
        print(f"cosim probe: {e}", file=sys.stderr)
        return 1


def _probe(args) -> int:
    import numpy as np
    from ..config import parse_assignment, resolve
    from ..plant.description import describe
    from ..plant.errors import FmuError
    from ..assemble import build_plant_model, make_plant
    desc = describe(args.fmu)
    for line in desc.lines():
        print(line)
    if not args.identify:
        return 0
    overrides = dict(parse_assignment(s) for s in (args.set or []))
    overrides.update({"plant.fmu": args.fmu, "plant.model": "fmu"})
    # the plant's input and output are scalars: FMI 3.0 arrays cannot be the default
    ins = [n for n, t in desc.inputs if t in ("Real", "Float64") and n not in desc.arrays]
    outs = [n for n, t in desc.outputs if t in ("Real", "Float64") and n not in desc.arrays]
    if "plant.input" not in overrides and len(ins) == 1:
        overrides["plant.input"] = ins[0]
    if "plant.output" not in overrides and len(outs) == 1:
        overrides["plant.output"] = outs[0]
    if "plant.interface" not in overrides and "cs" not in desc.interfaces:
        overrides["plant.interface"] = "me"
    cfg = resolve(overrides=overrides)
    plant_ss, _, dac = build_plant_model(cfg)
    from ..model.basis import sample_times
    from ..plant.identify import identify
    try:
        plant = make_plant(cfg, plant_ss, dac)
    except FmuError as e:
        print(f"cosim probe: the FMU {desc.model_name!r} failed while it was instantiated, configured and "
              f"initialised: {e}\n  what to do: {_setup_advice(cfg, desc)}", file=sys.stderr)
        return 1
    from .args import work_progress
    probing = work_progress("identifying", "probe period", False)
    try:
        # warn=False: the report's warnings are printed below, once each
        model = identify(plant, dac, sample_times(dac.basis.period, dac.basis.n_coeffs, cfg["basis.grid"]),
                         seed=cfg["sim.seed"], warn=False, progress=probing)
    except FmuError as e:
        print(f"cosim probe: the FMU {desc.model_name!r} failed while it was probed for identification: {e}\n"
              "  what to do: its log above says why; the probes reset the FMU, set its states' start values "
              "(plant.states) and step it through the DAC (plant.interface, dac.kind, sim.steps_per_period): "
              "change the setting the log points to, or check the FMU with the tool that exported it",
              file=sys.stderr)
        return 1
    finally:
        plant.close()
        probing.close()
    print(f"probed       input {cfg['plant.input']!r}, output {cfg['plant.output']!r}, interface "
          f"{cfg['plant.interface']}, DAC {dac.kind} with L = {dac.steps_per_period}, N = {dac.basis.n_coeffs}")
    for line in model.summary_lines():
        print(line)
    with np.printoptions(precision=4, suppress=False, linewidth=110):
        print("A_T =", np.array2string(model.A_T, prefix="A_T = "))
        print("H(t_n), first rows =", np.array2string(model.H(model.times[:3]), prefix="  "))
    for key in ("warning", "offset_warning"):
        if key in model.report:
            print(f"warning: {model.report[key]}")
    for text in model.report["checks"]:
        print(f"warning: {text}")
    return 1 if model.report["stop"] else 0


def _setup_advice(cfg, desc) -> str:
    """What to do when the FMU rejects its set-up: the parameter values the configuration gave it."""
    given = cfg.section("plant.parameters")
    if not given:
        return ("it fails with its own start values (no plant.parameters are set): check the FMU with the tool "
                f"that exported it, e.g. `fmpy simulate {desc.path}`")
    known = {name: (start, causality) for name, _, start, causality in desc.parameters}

    def item(name, value):
        start, causality = known.get(name, (None, ""))
        kind = "structural parameter, set in Configuration Mode, " if causality == "structuralParameter" else ""
        return f"plant.parameters.{name} = {value!r} ({kind}start {start})"
    return (f"the FMU refused a value of the configuration ({'; '.join(item(n, v) for n, v in given.items())}): "
            "give a value it accepts (its log above says why), or remove the key to keep the start value")
