"""``cosim view DIR``: open the rerun viewer on a finished run.
"""
from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    v = subparsers.add_parser("view", help="open the rerun viewer on a finished run (DIR or DIR/run.rrd)")
    v.add_argument("dir", metavar="DIR")
    v.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    from ..record.viewer import view
    path = Path(args.dir)
    rrd = path if path.suffix == ".rrd" else path / "run.rrd"
    if not rrd.is_file():
        print(f"cosim view: no recording at {rrd} (run `cosim run --out {path}` first)", file=sys.stderr)
        return 2
    view(rrd, wait=True)
    return 0
