"""The ``cosim`` command's entry point: what can start before the command line's imports starts here.

``cosim run`` with a recording starts the recording's writer process first (``cosim.record.writer``),
so its rerun import overlaps the ≈ 0.3 s of imports and the preparation of the run in this process.
A guess that turns out wrong (the arguments fail to parse) costs an idle process that ends with this one.
"""
from __future__ import annotations

import sys


def exit_after(code: int) -> None:
    """End the process with ``code``.  When this process loaded an FMU's native library, Python's own
    finalization is skipped after the exit handlers have run: such a library (an exporter's embedded Python,
    say) can run its static destructors after the interpreter is gone and crash at exit — seen as a
    segfault or heap corruption after an FMU refused a value — which would replace the exit status the
    command decided on."""
    fmu = sys.modules.get("cosim.plant.fmu")       # not imported: no FMU was loaded
    if fmu is None or not fmu.NATIVE_LOADED:
        sys.exit(code)
    import atexit
    import os
    atexit._run_exitfuncs()               # weakref finalizers, multiprocessing, temp files: as at a normal exit
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def console() -> None:
    """The ``cosim`` console script."""
    exit_after(main())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["run"] and not {"--no-rerun", "-h", "--help"} & set(argv):
        from .record.writer import prestart
        prestart()
    from .cli import main as cli_main
    return cli_main(argv)
