"""The ``cosim`` command's entry point: what can start before the command line's imports starts here.

``cosim run`` with a recording starts the recording's writer process first (``cosim.record.writer``),
so its rerun import overlaps the ≈ 0.3 s of imports and the preparation of the run in this process.
A guess that turns out wrong (the arguments fail to parse) costs an idle process that ends with this one.
"""
from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["run"] and not {"--no-rerun", "-h", "--help"} & set(argv):
        from .record.writer import prestart
        prestart()
    from .cli import main as cli_main
    return cli_main(argv)
