"""Opening a recording in the native rerun viewer shipped with rerun-sdk."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def rerun_executable() -> str:
    """The ``rerun`` viewer binary shipped with rerun-sdk (``RERUN_CLI_PATH`` overrides), so the process
    :func:`view` returns is the viewer itself (``python -m rerun`` would be a wrapper around it)."""
    import os
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    import shutil
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("the rerun viewer was not found (pip install rerun-sdk)")
    return found


def view(path: str | Path, wait: bool = False) -> subprocess.Popen:
    """Open ``path`` in the native rerun viewer (the ``rerun`` binary shipped with rerun-sdk)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no recording at {str(p)!r} (run `cosim run --out DIR` first)")
    proc = subprocess.Popen([rerun_executable(), str(p)])
    if wait:
        proc.wait()
    return proc
