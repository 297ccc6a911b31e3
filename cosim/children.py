"""How cosim starts Python processes of its own (the recording writer, the HIL nodes, a LocalCluster's
forkserver): this interpreter with ``-P`` — the current directory is not put first on the child's path, so a
``cosim`` directory where the user stands is never imported instead of this one — and this cosim's directory
first on ``PYTHONPATH``, so the child runs the same code as the parent whatever is installed."""
from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[1])          # the directory that holds the cosim package


def python(*args: str) -> list[str]:
    """The command line of a child interpreter running ``args`` (``python("-m", "cosim", "node", ...)``)."""
    return [sys.executable, "-P", *args]


def python_path(env: dict[str, str] | None = None) -> str:
    """``PYTHONPATH`` for a child: this cosim's directory, then what ``env`` (default: this process's) has."""
    rest = (os.environ if env is None else env).get("PYTHONPATH")
    return os.pathsep.join(p for p in (ROOT, rest) if p)


def environment(**extra: str) -> dict[str, str]:
    """This process's environment with ``python_path`` and ``extra`` set."""
    return {**os.environ, "PYTHONPATH": python_path(), **extra}
