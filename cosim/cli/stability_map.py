"""``cosim stability-map``: the ℓ1 loop's empirical stability map beside its certificate and the L2 boundary
(``cosim.studies.stability_map``), from sweeps it runs (or resumes) itself.

    cosim stability-map docs/stability/paper.toml docs/stability/unstable.toml docs/stability/resonant.toml
                        [--out out/stability] [--docs docs] [--dask ADDRESS | --workers N] [--quiet]
"""
from __future__ import annotations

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
    from ..studies.stability_map import write_all
    from ..sweep.runner import run_sweep
    from ..sweep.spec import expand, read_spec
    from ..sweep.table import TableError, read_rows
    specs = [Path(s) for s in args.specs]
    points = {s.stem: expand(read_spec(s)) for s in specs}     # every spec checked before anything runs
    try:
        return _run(args, specs, points, run_sweep, read_rows, write_all)
    except TableError as e:
        print(f"cosim stability-map: {e}", file=sys.stderr)
        return 2


def _run(args, specs, points, run_sweep, read_rows, write_all) -> int:
    plant_rows = {}
    with engine_from_args(args) as engine:
        for spec in specs:
            out = Path(args.out) / spec.stem
            bar = work_progress(f"sweep {spec.stem}", "run", args.quiet)
            try:
                outcome = run_sweep(points[spec.stem], out, engine, progress=bar)
            finally:
                if bar:
                    bar.close()
            if outcome.interrupted:
                print(f"cosim stability-map: interrupted; {out} keeps its rows: run the same command again to go on",
                      file=sys.stderr)
                return 130
            configs = {p.hash: p.config for p in points[spec.stem]}
            rows = [r for r in read_rows(out) if r["config_hash"] in configs]
            plant_rows[spec.stem] = (rows, lambda r, c=configs: c[r["config_hash"]])
            print(f"cosim stability-map: {spec.stem}: {len(rows)} runs in {out} ({outcome.ran} run now)",
                  file=sys.stderr)
        bar = work_progress("certificates", "seed", args.quiet)
        try:
            command = "cosim stability-map " + " ".join(args.specs)
            paths = write_all(plant_rows, Path(args.docs), command, engine, progress=bar)
        finally:
            if bar:
                bar.close()
    print("cosim stability-map: wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
