"""The project's C kernels, compiled on first use and cached: ``build_shared(source)`` returns the shared library.

The library is cached in ``<repo>/build/native/`` under a name hashing the source, compiler and flags, so
an edit or another compiler triggers a rebuild and nothing stale is loaded; it is built under a temporary
name and renamed, so another process never loads a half-written file.  The compiler is ``$CC`` if set,
else ``cc``, else ``gcc``.  Used by the FISTA kernel (``cosim.control.native``) and the Co-Simulation
stepping kernel (``cosim.plant.native``).
"""
from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

CACHE_DIR = Path(__file__).resolve().parents[1] / "build" / "native"
#: -ffp-contract=off: no fused multiply-add, so rounding matches the Python references on CPUs with FMA
FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off")
BUILD_TIMEOUT_S = 120


class BuildError(Exception):
    """No compiler, or the compiler refused the source (the message holds its output)."""


def compiler() -> list[str]:
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("cc", "gcc"):
        path = shutil.which(name)
        if path:
            return [path]
    raise BuildError("no C compiler found ($CC is unset and neither cc nor gcc is on PATH)")


def build_shared(source: Path, libs: tuple[str, ...] = ()) -> Path:
    """Compile ``source`` into the cache unless a library for this source, compiler and flags exists."""
    cc = compiler()
    key = hashlib.sha256(b"\0".join([source.read_bytes(), *(s.encode() for s in (*cc, *FLAGS, *libs))])).hexdigest()
    target = CACHE_DIR / f"{source.stem}-{key[:16]}.so"
    if target.exists():
        return target
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=CACHE_DIR, prefix=f".{source.stem}-", suffix=".so")
    os.close(fd)
    try:
        cmd = [*cc, *FLAGS, str(source), "-o", tmp, *libs]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
        except FileNotFoundError:
            raise BuildError(f"C compiler {cc[0]!r} not found") from None
        if proc.returncode != 0:
            raise BuildError(f"`{shlex.join(cmd)}` failed (exit {proc.returncode}):\n{proc.stderr.strip()[-2000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target
