"""``cosim probe FILE.fmu``: the FMU's interface and, with ``--identify``, the model identified from it.

    cosim probe FILE.fmu [--identify] [--set key=value ...]

Prints FMI version, Co-Simulation / Model Exchange, inputs, outputs, continuous states, parameters
and capabilities (input derivatives, FMU state get/set, variable steps).  ``--identify`` probes the
FMU through the DAC path of the configuration (``plant.input``, ``plant.output``,
``plant.interface``, ``dac.kind``, ``basis.*``, ``sim.*``, ``plant.parameters.*``) and prints the
identified G, H, A_T and their quality (linearity residuals, offset).
"""
from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np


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
    from ..config import parse_assignment, resolve
    from ..plant.description import describe
    from ..plant.errors import FmuSetupError
    from ..assemble import build_plant_model, make_plant
    desc = describe(args.fmu)
    for line in desc.lines():
        print(line)
    if not args.identify:
        return 0
    overrides = dict(parse_assignment(s) for s in (args.set or []))
    overrides.update({"plant.fmu": args.fmu, "plant.model": "fmu"})
    ins = [n for n, t in desc.inputs if t in ("Real", "Float64")]
    outs = [n for n, t in desc.outputs if t in ("Real", "Float64")]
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
    except FmuSetupError as e:
        print(f"cosim probe: {e}", file=sys.stderr)
        return 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = identify(plant, dac, sample_times(dac.basis.period, dac.basis.n_coeffs, cfg["basis.grid"]),
                             seed=cfg["sim.seed"])
    finally:
        plant.close()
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
    return 0
