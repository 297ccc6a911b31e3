"""``cosim reproduce``: check every numerical claim of the paper under each reading; writes the Markdown
report and its numbers as JSON beside it (``cosim.studies.reproduce``).

    cosim reproduce [PRESET | FILE.toml] [--set ...] [--out docs/reproduction.md] [--seeds N] [--quick]
                    [--workers N | --dask ADDRESS|local]

The closed-loop runs go to a local process pool over every core (``--workers N``), or to Dask (``--dask``);
the report is the same on every engine (only the printed time differs), so its command line leaves them out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..studies.defaults import BASE_SETTINGS, REPRODUCE_OUT, REPRODUCE_SEEDS
from .args import add_config_args, add_engine_args, config_from_args, engine_from_args


def cmd_reproduce(args) -> int:
    cmd = "cosim reproduce"
    if args.out != REPRODUCE_OUT:
        cmd += f" --out {args.out}"
    if args.seeds != REPRODUCE_SEEDS:
        cmd += f" --seeds {args.seeds}"
    if args.quick:
        cmd += " --quick"
    if args.config:
        cmd += f" {args.config}"
    if args.set:
        cmd += " --set " + " ".join(args.set)
    base = config_from_args(args, BASE_SETTINGS)
    step_args = argparse.Namespace(**{**vars(args), "config": "paper-step"})
    step_base = config_from_args(step_args, BASE_SETTINGS) if args.config in (None, "paper") else \
        base.replace(**{"reference.offset": 1.0, "reference.sin": [], "reference.cos": []})
    t0 = time.perf_counter()
    try:
        with engine_from_args(args) as engine:
            if hasattr(engine, "start"):             # the local pool's workers import while the claims are imported
                engine.start()                       # and planned here (≈ 1 s each, on the other core)
            from ..studies.reproduce.claims import build_report
            rep = build_report(base, step_base, seeds=args.seeds, quick=args.quick, quiet=args.quiet, command=cmd,
                               engine=engine)
    except KeyboardInterrupt:
        print("cosim reproduce: interrupted; nothing written", file=sys.stderr)
        return 130
    from ..studies.reproduce.claims import PAPER
    from ..studies.reproduce.report import render
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(rep))
    data = out.with_suffix(".json")
    data.write_text(json.dumps(rep.to_json(), indent=1, ensure_ascii=False) + "\n")
    print(f"cosim reproduce: {rep.runs} runs in {time.perf_counter() - t0:.1f} s on {engine.name}; wrote {out} and "
          f"{data}")
    for key, (claim, paper) in PAPER.items():
        print(f"  {key:3s} {claim}: paper {paper}; holds under {', '.join(rep.holds_under(key)) or 'none'}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``cosim reproduce`` to the ``cosim`` command line."""
    p = subparsers.add_parser("reproduce", help="check every numerical claim of the paper under each reading; "
                              "writes a Markdown report")
    add_config_args(p)
    p.add_argument("--out", metavar="FILE", default=REPRODUCE_OUT, help=f"Markdown report (default {REPRODUCE_OUT})")
    p.add_argument("--seeds", type=int, default=REPRODUCE_SEEDS, metavar="N",
                   help=f"sampling seeds per seed-dependent value (default {REPRODUCE_SEEDS})")
    p.add_argument("--quick", action="store_true", help="preset and closed grid only, one seed, four μ values")
    add_engine_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)
    return p
