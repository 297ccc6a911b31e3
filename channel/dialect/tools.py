"""mavgen on the project's dialect (``cosim_ncs.xml``): the Python module it imports, and — generated where
they are used, never committed — the Wireshark Lua dissector and the C headers embedded peers decode with.

Wire protocol 2.0 is forced: under mavgen's default (1.0) every message id above 255 — all of ours — is
dropped without an error.  The output depends only on the XML (mavgen writes file basenames, no dates).

    python -m channel.dialect.tools python [OUT.py]     # the committed channel/dialect/cosim_ncs.py
    python -m channel.dialect.tools wireshark OUT.lua   # tshark -X lua_script:OUT.lua -r capture.pcapng
    python -m channel.dialect.tools c OUTDIR            # #include "OUTDIR/cosim_ncs/mavlink.h"
    python -m channel.dialect.tools install             # pymavlink's own tools then know the dialect:
                                                        # mavlogdump.py --dialect cosim_ncs LOG.tlog

The dissector is mavgen's own: it decodes MAVLink on UDP port 14550, the plant's port in captures
(``channel.capture``), and TCP 5760–5763.
"""
from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

DIALECT_DIR = Path(__file__).resolve().parent
XML = DIALECT_DIR / "cosim_ncs.xml"
PYTHON_MODULE = DIALECT_DIR / "cosim_ncs.py"
LANGUAGES = {"python": "Python3", "wireshark": "WLua", "c": "C"}


def install() -> Path:
    """Copy the committed module into pymavlink's MAVLink 2 dialects (``pymavlink/dialects/v20/``), where
    ``mavutil.set_dialect`` and so every pymavlink tool (``mavlogdump.py --dialect cosim_ncs``) import
    dialects from — what a MAVLink user does with a dialect of their own.  ``make`` runs it at set-up."""
    import shutil

    import pymavlink.dialects.v20 as v20
    target = Path(v20.__file__).resolve().parent / PYTHON_MODULE.name
    if not target.exists() or target.read_bytes() != PYTHON_MODULE.read_bytes():
        shutil.copyfile(PYTHON_MODULE, target)
    return target


def generate(language: str, output: Path) -> Path:
    """Run mavgen (validated, MAVLink 2.0) on the dialect XML for ``language`` (a key of ``LANGUAGES``);
    returns ``output`` (a file for python and wireshark, a directory for c)."""
    from pymavlink.generator import mavgen, mavparse
    if language not in LANGUAGES:
        raise ValueError(f"language {language!r}: one of {', '.join(LANGUAGES)}")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    opts = mavgen.Opts(str(output), wire_protocol=mavparse.PROTOCOL_2_0, language=LANGUAGES[language],
                       validate=True)
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        ok = mavgen.mavgen(opts, [str(XML)])
    made = output / "cosim_ncs" / "mavlink.h" if language == "c" else output
    if not ok or not made.exists():
        raise RuntimeError(f"mavgen ({LANGUAGES[language]}) failed for {XML}:\n{log.getvalue()}")
    return output


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["install"]:
        print(install())
        return 0
    if not argv or argv[0] not in LANGUAGES or (argv[0] != "python" and len(argv) < 2):
        print(__doc__.split("\n\n")[2], file=sys.stderr)
        return 2
    out = Path(argv[1]) if len(argv) > 1 else PYTHON_MODULE
    print(generate(argv[0], out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
