"""``cosim stability-map``: the ℓ1 loop's empirical stability map beside its certificate and the L2 boundary
(``cosim.studies.stability.map``, ``cosim.studies.stability.report``), from sweeps it runs (or resumes) itself.

    cosim stability-map docs/stability/paper.toml docs/stability/unstable.toml docs/stability/resonant.toml
                        [--out out/stability] [--docs docs] [--dask ADDRESS | --workers N] [--quiet]
"""
from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from .args import add_engine_args, engine_from_args, work_progress


def register(subparsers) -> None:
    p = subparsers.add_parser("stability-map", help="the ℓ1 loop's stability over μ × K × iterations × start on "
                                                    "each spec's plant: runs, certificate, L2 boundary, "
                                                    "docs/stability.md")
    p.add_argument("specs", nargs="+", metavar="SPEC.toml",
                   help="stability sweep specs (docs/stability/*.toml); the plant's name is the file's stem")
    p.add_argument("--out", default="out/stability", metavar="DIR",
                   help="where each spec's sweep table goes, DIR/<stem> (resumed; default out/stability)")
    p.add_argument("--docs", default="docs", metavar="DIR",
                   help="where stability.md, stability/summary.csv and figures/stability_*.png go (default docs)")
    add_engine_args(p, "the runs and the certificates")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_stability_map)


def cmd_stability_map(args) -> int:
    from ..studies.stability.report import write_all
    from ..sweep.spec import expand, read_spec
    from ..sweep.table import TableError
    specs = [Path(s) for s in args.specs]
    points = {s.stem: expand(read_spec(s)) for s in specs}     # every spec checked before anything runs
    plant_rows = {}
    try:
        with engine_from_args(args) as engine:
            for spec in specs:
                rows = sweep_rows(spec.stem, points[spec.stem], Path(args.out) / spec.stem, engine, args.quiet)
                if rows is None:
                    return 130
                plant_rows[spec.stem] = rows
            with bar("certificates", "seed", args.quiet) as progress:
                paths = write_all(plant_rows, Path(args.docs), "cosim stability-map " + " ".join(args.specs),
                                  engine, progress=progress)
    except TableError as e:
        print(f"cosim stability-map: {e}", file=sys.stderr)
        return 2
    print("cosim stability-map: wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def sweep_rows(plant: str, points, out: Path, engine, quiet: bool):
    """Run (or resume) one plant's sweep into ``out``: its rows and the configuration of a row, or None when
    Ctrl-C ended it (the table keeps what was done)."""
    from ..sweep.runner import run_sweep
    from ..sweep.table import read_rows
    with bar(f"sweep {plant}", "run", quiet) as progress:
        outcome = run_sweep(points, out, engine, progress=progress)
    if outcome.interrupted:
        print(f"cosim stability-map: interrupted; {out} keeps its rows: run the same command again to go on",
              file=sys.stderr)
        return None
    configs = {p.hash: p.config for p in points}
    rows = [r for r in read_rows(out) if r["config_hash"] in configs]
    print(f"cosim stability-map: {plant}: {len(rows)} runs in {out} ({outcome.ran} run now)", file=sys.stderr)
    return rows, lambda r: configs[r["config_hash"]]


@contextlib.contextmanager
def bar(desc: str, unit: str, quiet: bool):
    """``work_progress``'s ``progress(done, total)`` (None when quiet), closed on the way out."""
    progress = work_progress(desc, unit, quiet)
    try:
        yield progress
    finally:
        if progress:
            progress.close()
