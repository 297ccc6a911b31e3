"""``cosim delays``: RMS error against link rate and against a fixed delay, with and without delay
compensation (``cosim.studies.delays``); writes a CSV, a figure and the findings as Markdown.

    cosim delays [PRESET | FILE.toml] [--set ...] [--out docs] [--seeds N] [--quick] [--no-fmu]
"""
from __future__ import annotations

from pathlib import Path

from ..studies.defaults import DELAYS_SEEDS
from .args import add_config_args, config_from_args


def register(subparsers) -> None:
    p = subparsers.add_parser("delays", help="RMS against link rate and fixed delay, with and without "
                              "compensation (CSV, PNG and docs/delays.md)")
    add_config_args(p)
    p.add_argument("--out", metavar="DIR", default="docs", help="writes DIR/delays.csv, DIR/delays.png and "
                                                                "DIR/delays.md (default docs)")
    p.add_argument("--seeds", type=int, default=DELAYS_SEEDS, metavar="N",
                   help=f"seeds per point (default {DELAYS_SEEDS})")
    p.add_argument("--quick", action="store_true", help="three rates, three delays, one seed (a smoke test)")
    p.add_argument("--no-fmu", action="store_true", help="skip the FMU cross-check points")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_delays)


def cmd_delays(args) -> int:
    from ..studies.delays import run_study, write_all
    cmd = "cosim delays" + (f" --out {args.out}" if args.out != "docs" else "") + \
        (f" --seeds {args.seeds}" if args.seeds != DELAYS_SEEDS else "") + (" --quick" if args.quick else "")
    study = run_study(config_from_args(args), seeds=args.seeds, quick=args.quick, quiet=args.quiet, command=cmd,
                      fmu=not args.no_fmu)
    paths = write_all(study, Path(args.out))
    print(f"cosim delays: {sum(len(p.rms) for p in study.points)} runs in {study.seconds:.1f} s; wrote "
          + ", ".join(str(p) for p in paths.values()))
    return 0
