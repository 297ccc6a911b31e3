"""The verdict's open loop (``cosim.verdict.open_loop``: ‖e_k‖² with u = 0) kept in this process and on disk, so a
study's runs of one plant, and a configuration run again, do not run their plant twice.

An open loop depends on the plant (the FMU's bytes, not its path; every ``plant.*`` key), the DAC, the basis, the
reference, T and L — not on the controller, the channel or the seed — and on the code that computes it.  The key
is the SHA-256 of all of these: the FMU file's digest, the canonical JSON of those keys, and the digest of the
sources that shape a plant's response (``cosim/plant``, ``cosim/model``, ``cosim/verdict.py``,
``cosim/assemble.py``), so an edit to any of them is a new key and a verdict is never judged on a stale open loop.

Entries are JSON ({"periods": P, "error_sq": [...]}, floats written by ``repr`` and read back to the bit) in
``<repo>/build/open_loop/`` beside the built FMUs, written whole (``cosim.atomic``), and the last ``KEPT`` in memory.
An entry of P periods serves any run of up to P periods (the open loop of fewer periods is its prefix; one that
stopped early at a non-finite error serves every length).  A corrupt or unreadable entry counts as missing.
``COSIM_OPEN_LOOP_CACHE = off`` turns the disk off (memory stays); a directory in it moves it.
"""
from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
DEFAULT_DIR = _PACKAGE.parent / "build" / "open_loop"


def cache_dir() -> Path | None:
    """Where entries live, or None when the cache is off."""
    where = os.environ.get("COSIM_OPEN_LOOP_CACHE", "")
    if where.lower() in ("off", "0", "no"):
        return None
    return Path(where) if where else DEFAULT_DIR


@lru_cache(maxsize=None)
def _code_digest() -> str:
    h = hashlib.sha256()
    files = sorted([*(_PACKAGE / "plant").rglob("*.py"), *(_PACKAGE / "plant").rglob("*.c"),
                    *(_PACKAGE / "model").rglob("*.py"), _PACKAGE / "verdict.py", _PACKAGE / "assemble.py"])
    for f in files:
        h.update(str(f.relative_to(_PACKAGE)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=64)
def _file_digest(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def key(cfg, fmu_path: str | Path | None) -> str:
    """The entry's name for ``cfg`` on the plant file ``fmu_path`` (None: no FMU, the exact plant)."""
    parts = {name: cfg.section(name) for name in ("plant", "dac", "basis", "reference")}
    parts["plant"] = {k: v for k, v in parts["plant"].items() if k != "fmu"}      # the bytes count, not the path
    parts["builtin"] = not cfg["plant.fmu"]       # the built-in plant also gets (A, b, c, d, x0) as parameters
    parts.update(T=cfg["sim.period"], L=cfg["sim.steps_per_period"], N=cfg.n_coeffs, code=_code_digest())
    if fmu_path is not None:
        st = Path(fmu_path).stat()
        parts["fmu_sha256"] = _file_digest(str(Path(fmu_path).resolve()), st.st_size, st.st_mtime_ns)
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


#: entries of this process by name: (periods computed, ‖e_k‖²), the last ``KEPT``
_MEMORY: dict[str, tuple[int, list[float]]] = {}
KEPT = 64


def _serve(computed: int, errors: list[float], periods: int) -> list[float] | None:
    if computed >= periods or len(errors) < computed:     # a prefix, or it stopped early (not finite)
        return errors[:periods]
    return None


def _remember(name: str, computed: int, errors: list[float]) -> None:
    if name not in _MEMORY and len(_MEMORY) >= KEPT:
        _MEMORY.pop(next(iter(_MEMORY)))
    _MEMORY[name] = (computed, errors)


def load(name: str, periods: int) -> list[float] | None:
    """The first ``periods`` open-loop errors of entry ``name`` (from memory, else from disk), or None."""
    if name in _MEMORY:
        served = _serve(*_MEMORY[name], periods)
        if served is not None:
            return served
    where = cache_dir()
    if where is None:
        return None
    try:
        entry = json.loads((where / f"{name}.json").read_text())
        computed, errors = int(entry["periods"]), [float(v) for v in entry["error_sq"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    served = _serve(computed, errors, periods)
    if served is not None:
        _remember(name, computed, errors)
    return served


def store(name: str, periods: int, error_sq: list[float]) -> None:
    """Keep ``error_sq`` (the open loop of ``periods`` periods) as entry ``name``, in memory and on disk; a disk
    that cannot be written is left alone (the run does not depend on it)."""
    _remember(name, periods, list(error_sq))
    where = cache_dir()
    if where is None:
        return
    from .atomic import write_bytes
    try:
        where.mkdir(parents=True, exist_ok=True)
        write_bytes(where / f"{name}.json", json.dumps({"periods": periods, "error_sq": [repr(float(v)) for v in
                                                                                          error_sq]}).encode())
    except OSError:
        pass
