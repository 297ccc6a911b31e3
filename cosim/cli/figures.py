"""``cosim figures``: the paper's Figs. 2-4 (PNG + CSV) from closed-loop runs (``cosim.studies.figures``).

    cosim figures --out DIR [PRESET | FILE.toml] [--set key=value ...] [--fmu] [--seeds N] [--quick]
                  [--workers N | --dask ADDRESS|local]

Runs use the exact LTI period map and the ideal channel (``BASE_SETTINGS``) unless ``--fmu`` or
``--set`` say otherwise; they go to a local process pool over every core (``--workers N``), or to Dask
(``--dask``), and give the same CSVs on every engine.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..studies.defaults import BASE_SETTINGS, FIGURES_SEEDS
from .args import add_config_args, add_engine_args, config_from_args, engine_from_args


def cmd_figures(args) -> int:
    from ..studies.figures import make_figures
    t0 = time.perf_counter()
    cfg = config_from_args(args, [*BASE_SETTINGS, *(["plant.model=fmu"] if args.fmu else [])])
    try:
        with engine_from_args(args) as engine:
            paths = make_figures(cfg, Path(args.out), seeds=args.seeds, quick=args.quick, quiet=args.quiet,
                                 engine=engine)
    except KeyboardInterrupt:
        print("cosim figures: interrupted", file=sys.stderr)
        return 130
    print(f"cosim figures ({cfg.source}, plant {cfg['plant.model']}, channel "
          f"{'on' if cfg['channel.enabled'] else 'ideal'}): wrote {len(paths)} files to {args.out} "
          f"in {time.perf_counter() - t0:.1f} s on {engine.name}")
    for p in paths.values():
        print(f"  {p}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``cosim figures`` to the ``cosim`` command line."""
    p = subparsers.add_parser("figures", help="the paper's Figs. 2-4 (PNG + CSV) from closed-loop runs")
    add_config_args(p)
    p.add_argument("--out", metavar="DIR", required=True, help="directory for fig2/3/4 .png and .csv")
    p.add_argument("--fmu", action="store_true", help="run on the FMU plant (plant.model = fmu) instead of "
                   "the exact LTI period map")
    p.add_argument("--seeds", type=int, default=FIGURES_SEEDS, metavar="N",
                   help=f"sampling seeds for the Fig. 2 ℓ1 sweep (default {FIGURES_SEEDS})")
    p.add_argument("--quick", action="store_true", help="few μ points and one seed (a smoke test)")
    add_engine_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_figures)
    return p
