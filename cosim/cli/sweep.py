"""``cosim sweep``: many ordinary runs from a spec, one row each in DIR/results.parquet (and results.csv).

    cosim sweep SPEC.toml --out DIR [--dask tcp://HOST:PORT | --dask local] [--workers N] [--quiet]

The spec format is in ``cosim.sweep.spec`` (and ``cosim sweep --help``).  The whole spec is checked before
the first run (exit 2, nothing written); a rerun skips the points already in the table; a point that fails
is a row with its verdict; Ctrl-C keeps every completed row (exit 130).
"""
from __future__ import annotations

import argparse
import sys

from . import args as cli_args
from .args import add_engine_args, work_progress

EPILOG = """\
spec (TOML):
  name = "mu-bits"                           # optional
  record = [0, {"control.mu" = 0.002}]       # optional: points that also write run.rrd (by number or values)

  [base]
  config = "paper"                           # a preset, or a config file (relative to the spec)
  set = {"plant.model" = "exact", "sim.periods" = 50}

  [axes]                                     # the product of these axes and of every [[zip]] group
  "control.mu" = {logspace = [1e-4, 1e-1, 7]}  # 7 values, 1e-4 .. 0.1 evenly in log (end values, not exponents)
  "channel.rate_bps" = {linspace = [500, 2000, 4]}
  "sim.seed" = {range = [1, 5]}              # integers 1..5 ([a, b, step] too)
  "control.method" = ["l1", "l2"]            # a list of values

  [[zip]]                                    # these change together (equal lengths)
  "channel.value_coding" = ["float32", "uniform"]
  "channel.value_bits" = [12, 8]

Any key of `cosim keys` can be an axis. Points are numbered from 0, the first axis varying slowest.
Paths in values (plant.fmu) are read from the current directory; on Dask the file is shipped to the workers.
Results: pandas.read_parquet("DIR/results.parquet"), one row per run (the axis keys, verdict, message,
rms, average_sparsity, payload bits, bit rate, frames, wall_s, versions, config_hash). Rerunning the
same command runs only the points whose configuration hash is not in the table.
"""


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``cosim sweep`` to the ``cosim`` command line."""
    p = subparsers.add_parser("sweep", help="many runs from a spec: a Parquet table, resumable, local cores or Dask",
                              description="Run every point of a sweep spec (one ordinary closed-loop run each) and "
                                          "write one row per run to DIR/results.parquet and DIR/results.csv.",
                              epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep spec")
    p.add_argument("--out", metavar="DIR", required=True, help="the results directory (resumed if it has a table)")
    add_engine_args(p, "the points")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args) -> int:
    from functools import partial
    from pathlib import Path

    from ..sweep.base import EngineError, check_choice
    from ..sweep.engine import Ahead, make_engine
    from ..sweep.forkserver import start_forkserver
    from ..sweep.table import PARQUET, TableError
    try:
        check_choice(args.dask, args.workers)
    except EngineError as e:
        print(f"cosim sweep: {e}", file=sys.stderr)
        return 2
    # a new table runs every point: what of the engine can start starts now, beside the sweep's preparation (a
    # LocalCluster's forkserver at once; the pool's workers once the points are counted), so the first points do
    # not wait for its workers; a resumed table may have nothing left to run, and its engine starts only if it has
    fresh = args.dask in (None, "local") and not (Path(args.out) / PARQUET).exists()
    if fresh and args.dask == "local":
        start_forkserver()
    from ..sweep.runner import run_sweep
    from ..sweep.spec import expand, read_spec
    points = expand(read_spec(args.spec))    # every check before anything is written (SpecError: exit 2)
    ahead = Ahead(args.dask, args.workers, len(points)) if fresh else None
    bars: list = []                          # the bar starts after the plan line, at the first progress call

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(work_progress("sweep", "run", args.quiet))
        if bars[0]:
            bars[0](done, total)

    def plan(o) -> None:
        where = f" on {o.engine}" if o.to_run else ""
        print(f"cosim sweep {args.spec}: {o.points} points, {o.skipped} already in {args.out}/{PARQUET}, "
              f"{o.to_run} to run{where}", file=sys.stderr, flush=True)

    try:
        outcome = run_sweep(points, args.out, ahead or partial(make_engine, args.dask, args.workers),
                            progress=progress, on_plan=plan)
    except (EngineError, TableError) as e:
        print(f"cosim sweep: {e}", file=sys.stderr)
        return 2
    finally:
        if ahead is not None:                # not taken (the table could not be used): stopped
            ahead.close()
        if bars and bars[0]:
            bars[0].close()
        # the table is closed and the engine's processes have ended, whether it ran or was refused
        cli_args.NOTHING_LEFT_TO_FINALISE = True
    counts = ", ".join(f"{v} {n}" for v, n in sorted(outcome.verdicts.items())) or "nothing run"
    rate = f" ({outcome.ran / outcome.wall_s:.2f} runs/s)" if outcome.ran and outcome.wall_s > 0 else ""
    print(f"cosim sweep {args.spec}: ran {outcome.ran} of {outcome.to_run} in {outcome.wall_s:.1f} s{rate}: {counts}")
    print(f"  table {args.out}/{PARQUET} ({outcome.rows} rows) and {args.out}/results.csv")
    if outcome.interrupted:
        print(f"cosim sweep: interrupted; the {outcome.rows} completed rows are kept: run the same command again to "
              "go on", file=sys.stderr)
        return 130
    return 0
