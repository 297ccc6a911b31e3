"""``cosim tradeoff``: the bits-versus-control study from its sweep tables (``cosim.studies.tradeoff``).

    cosim sweep docs/tradeoff/l1.toml --out out/tradeoff/l1
    cosim sweep docs/tradeoff/baselines.toml --out out/tradeoff/baselines
    cosim tradeoff out/tradeoff/l1 out/tradeoff/baselines [--docs docs] [--no-fmu]
"""
from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("tradeoff", help="the bits-versus-control study from sweep tables: Pareto fronts, "
                                               "the best configuration per bit budget, docs/tradeoff.md")
    p.add_argument("tables", nargs="+", metavar="DIR", help="sweep output directories (their results.parquet)")
    p.add_argument("--docs", default="docs", metavar="DIR",
                   help="where tradeoff.md, tradeoff/summary.csv and figures/tradeoff_*.png go (default docs)")
    p.add_argument("--no-fmu", action="store_true", help="skip the spot check of the front on the FMU path")
    p.set_defaults(func=cmd_tradeoff)


def cmd_tradeoff(args) -> int:
    from ..studies.tradeoff import write_all
    command = "cosim tradeoff " + " ".join(args.tables) + ("" if args.docs == "docs" else f" --docs {args.docs}")
    paths = write_all([Path(t) for t in args.tables], Path(args.docs), command, fmu=not args.no_fmu)
    print("cosim tradeoff: wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
