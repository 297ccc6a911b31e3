"""``cosim capacity``: how many loops one medium carries (``cosim.studies.capacity``), for each plant mix,
controller variant and medium kind over the seeds; writes DIR/fleet.csv, DIR/fleet.md and DIR/fleet.png.

    cosim capacity [--out docs] [--quick] [--workers N | --dask ADDRESS|local] [--quiet]
"""
from __future__ import annotations

import time

from .args import add_engine_args, engine_from_args, work_progress


def register(subparsers) -> None:
    p = subparsers.add_parser("capacity", help="how many loops a medium carries within 10 %% of their RMS alone "
                              "(docs/fleet.md)")
    p.add_argument("--out", metavar="DIR", default="docs", help="writes DIR/fleet.csv, DIR/fleet.md, DIR/fleet.png "
                                                                "(default docs)")
    p.add_argument("--quick", action="store_true", help="a smoke test: the paper mix, two variants, two media, "
                                                        "two seeds, fleets of up to 8")
    add_engine_args(p, "the capacity searches")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_capacity)


def cmd_capacity(args) -> int:
    from ..studies.capacity import run_study, write_all
    command = "cosim capacity" + (f" --out {args.out}" if args.out != "docs" else "") + (" --quick" if args.quick else "")
    t0 = time.perf_counter()
    bar = work_progress("capacity", "search", args.quiet)
    try:
        with engine_from_args(args) as engine:
            rows = run_study(engine, quick=args.quick, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    paths = write_all(rows, args.out, command)
    print(f"cosim capacity: {len(rows)} searches in {time.perf_counter() - t0:.0f} s; wrote "
          + ", ".join(str(p) for p in paths.values()))
    return 0
