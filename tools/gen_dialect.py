"""Regenerate ``channel/dialect/cosim_ncs.py`` from ``channel/dialect/cosim_ncs.xml`` with pymavlink's mavgen.

Wire protocol 2.0 is forced: under mavgen's default (1.0) every message id above 255 -- all of ours --
is dropped without an error. The output depends only on the XML (mavgen writes file basenames, no dates),
so regenerating reproduces the committed module byte for byte (tests/test_framing.py checks this).

    python tools/gen_dialect.py [OUTPUT.py]
"""
from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

from pymavlink.generator import mavgen, mavparse

DIALECT_DIR = Path(__file__).resolve().parents[1] / "channel" / "dialect"
XML = DIALECT_DIR / "cosim_ncs.xml"
OUTPUT = DIALECT_DIR / "cosim_ncs.py"


def generate(output: Path = OUTPUT) -> Path:
    """Run mavgen (validated, MAVLink 2.0, Python3) on the dialect XML; return the written module path."""
    opts = mavgen.Opts(str(output), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True)
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        ok = mavgen.mavgen(opts, [str(XML)])
    if not ok or not output.exists():
        raise RuntimeError(f"mavgen failed for {XML}:\n{log.getvalue()}")
    return output


if __name__ == "__main__":
    print(generate(Path(sys.argv[1]) if len(sys.argv) > 1 else OUTPUT))
