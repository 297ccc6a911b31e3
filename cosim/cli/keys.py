"""``cosim keys``: every configuration key with its default and meaning, then the keys an FMU names
(``plant.parameters.NAME``) and how FMI 3.0 arrays, structural parameters and ``plant.states`` are given.
"""
from __future__ import annotations

import json

from ..config import DYNAMIC_PREFIXES, SCHEMA

#: the keys under a dynamic prefix (``config.DYNAMIC_PREFIXES``), each as (key, lines of its explanation)
DYNAMIC_HELP = {
    "plant.parameters.": ("plant.parameters.NAME", [
        "sets the FMU variable NAME (a parameter, or the start value of a variable that takes one) before",
        "the run; NAME is the FMU's own name, dots and brackets included, as `cosim probe FILE.fmu` lists it",
        "(names are case-sensitive). Value: a number or true/false; for an FMI 3.0 array a list of all its",
        "values, a matrix as a nested list of rows (row-major, the order FMI 3.0 stores an array in):",
        "[[1, 2], [3, 4]] gives A[1,1] = 1, A[1,2] = 2, A[2,1] = 3, A[2,2] = 4.",
        "Structural parameters (FMI 3.0 causality structuralParameter; `cosim probe` lists them apart, with",
        "the arrays they size) are given the same way: cosim sets them in Configuration Mode, after",
        "instantiation and before initialisation, so the arrays they size take the new size; give those",
        "arrays with the new number of values. Other parameters are set in Initialization Mode.",
        "command line:  --set plant.parameters.spring.c=50 plant.parameters.gains=[1.0,2.0,3.0]",
        "TOML file:     [plant.parameters]",
        "               \"damper.d\" = 15.0        # a dotted name, quoted or not, is the key damper.d",
        "               gains = [1.0, 2.0, 3.0]  # an FMI 3.0 array of 3",
        "               n = 3                    # a structural parameter",
        "               \"A[2,1]\" = -50.0         # brackets need the quotes",
    ]),
}

STATES_HELP = [
    "an FMU that declares no continuous states (`cosim probe` prints \"states none: ...\") needs the",
    "variables that form x[k] named: plant.states = [\"mass.s\", \"mass.v\"] in TOML, or on the command",
    "line --set 'plant.states=[\"mass.s\",\"mass.v\"]'; they must determine the future output (positions and",
    "velocities, integrator outputs), and an FMI 3.0 array counts with all its elements. With declared",
    "states the default [] reads them.",
]


def register(subparsers) -> None:
    k = subparsers.add_parser("keys", help="list every configuration key")
    k.set_defaults(func=cmd_keys)


def cmd_keys(args) -> int:
    width = max(map(len, SCHEMA))
    for key, spec in SCHEMA.items():
        print(f"{key:{width}s}  {json.dumps(spec.default):28s}  {spec.help}")
    print("\nKeys named by the FMU, and how FMU values are given:\n")
    indent = " " * (width + 2)
    for prefix in DYNAMIC_PREFIXES:
        key, lines = DYNAMIC_HELP.get(prefix, (prefix + "NAME", [DYNAMIC_PREFIXES[prefix].__doc__ or ""]))
        print(f"{key:{width}s}  {lines[0]}")
        for line in lines[1:]:
            print(indent + line)
    print(f"{'plant.states':{width}s}  {STATES_HELP[0]}")
    for line in STATES_HELP[1:]:
        print(indent + line)
    return 0
