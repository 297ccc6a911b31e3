"""One sweep point → one row: an ordinary run through ``cosim.loop.run`` (the path of ``cosim run``: the
channel from ``cosim.assemble.make_channel``, ``keep="scalars"``) and its metrics, with whatever went
wrong inside the point as the row's verdict and message, so one point never stops a sweep.

Verdicts: ``ok`` and ``poor`` (the loop ran; ``cosim.verdict``), ``unstable`` (it diverged), ``failed`` (an
FMI call failed, or the FMU cannot be used as configured: ``FmuError``, ``FmuSetupError``,
``UnfitModelError``, a build error), ``crashed`` (any other exception — a bug, named by its type — or the
worker process died under the point: ``crashed_row``, the engines' ``on_error``).

A task is a plain dict: ``values`` (the resolved
configuration), ``source``, ``record`` and ``files`` (configuration key → [file name, SHA-256, the bytes or
an engine's handle to them] for workers that do not share the sweep's disk: written once per machine under
its temp dir, named by the hash).
"""
from __future__ import annotations

import hashlib
import os
import socket
import tempfile
import time
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_bytes

#: the row's columns after the point's keys, and their Arrow types (``pyarrow`` type names)
ROW_FIELDS: dict[str, str] = {
    "verdict": "string", "message": "string", "periods_completed": "int64",
    "rms": "float64", "average_sparsity": "float64", "open_loop_rms": "float64",
    "mean_payload_bits": "float64", "mean_frame_bytes": "float64", "mean_wire_bits": "float64",
    "bit_rate_bps": "float64",
    "frames_sent": "int64", "frames_delivered": "int64", "frames_late": "int64", "frames_lost": "int64",
    "frames_rejected": "int64", "dropout_periods": "int64", "budget_dropped_groups": "int64",
    "max_quant_error": "float64", "state_growth": "float64", "max_state_norm": "float64",
    "wall_s": "float64", "recording": "string", "worker": "string", "finished_utc": "string",
}
#: columns that differ from run to run of the same configuration (timing, where, when, versions)
VOLATILE = ("wall_s", "recording", "worker", "finished_utc")
#: channel metrics: row column → key of ``summary()["channel"]`` (``frames_*`` come from its ``frames``)
_CHANNEL = ("mean_payload_bits", "mean_frame_bytes", "mean_wire_bits", "bit_rate_bps", "dropout_periods",
            "budget_dropped_groups", "max_quant_error")
_FRAMES = ("sent", "delivered", "late", "lost", "rejected")


@lru_cache(maxsize=1)
def version_columns() -> dict[str, str]:
    """``version_<package>`` → version of the packages a run depends on, in this process."""
    from ..record.metadata import versions
    return {f"version_{name.replace('-', '_')}": v for name, v in versions().items()}


def state_growth(x: list[np.ndarray]) -> tuple[float | None, float | None]:
    """(growth, max ‖x[k]‖) of a run's states x[0..n−1].

    growth = (max of ‖x[k]‖ over the second half / max over the first half)^(1/h), h = n − ⌊n/2⌋ (about the
    distance of the two maxima): the factor per period by which the envelope of ‖x[k]‖ grows (> 1, a diverging loop: its rate)
    or decays (< 1); ≈ 1 for a loop that stays bounded and is kept moving by the reference.  None when the
    first half rests at x = 0 or the run has fewer than two states.
    """
    if len(x) < 2:
        return None, (float(np.linalg.norm(x[0])) if x else None)
    norms = np.linalg.norm(np.asarray(x, dtype=float), axis=1)
    h = len(norms) // 2
    first, second = norms[:h].max(), norms[h:].max()
    top = float(max(first, second))
    if not (first > 0 and np.isfinite(top)):
        return None, top
    return float((second / first) ** (1.0 / (len(norms) - h))), top


def metrics(result) -> dict[str, Any]:
    """The row's metrics from a run's ``Result`` (the channel's from ``summary()["channel"]``)."""
    s = result.summary()
    ch = s.get("channel") or {}
    frames = ch.get("frames") or {}
    growth, top = state_growth(result.x)
    row = {"verdict": result.verdict, "message": result.message, "periods_completed": result.periods,
           "rms": s["rms_error"], "average_sparsity": s["average_sparsity"],
           "open_loop_rms": (s.get("control") or {}).get("open_loop_rms"),
           "state_growth": growth, "max_state_norm": top}
    row.update({k: ch.get(k) for k in _CHANNEL})
    row.update({f"frames_{k}": frames.get(k) for k in _FRAMES})
    return row


def shipped_path(name: str, digest: str) -> Path:
    """Where a shipped file lives on a worker's machine."""
    return Path(tempfile.gettempdir()) / "cosim-sweep-files" / digest / name


def materialise(name: str, digest: str, shared: Any) -> Path:
    """A shipped file in this machine's temp dir, written once (named by its hash) and checked; ``shared``:
    the bytes, or an engine's handle whose ``data()`` fetches them (only when the file is not there yet)."""
    path = shipped_path(name, digest)
    if path.is_file():
        return path
    data = shared if isinstance(shared, bytes) else shared.data()
    if hashlib.sha256(data).hexdigest() != digest:
        raise ValueError(f"the shipped file {name!r} arrived damaged (its SHA-256 differs)")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, data)
    return path


def _failures() -> tuple[type, ...]:
    from ..cbuild import BuildError
    from ..plant.errors import FmuBuildError, FmuError, FmuSetupError, UnfitModelError
    return FmuError, FmuSetupError, UnfitModelError, FmuBuildError, BuildError


def _run(task: dict[str, Any]) -> dict[str, Any]:
    from ..assemble import make_channel
    from ..config import resolve
    from ..loop import run
    values = dict(task["values"])
    for key, (name, digest, shared) in task.get("files", {}).items():
        values[key] = str(materialise(name, digest, shared))
    cfg = resolve(None, overrides=values, source=task.get("source", ""))
    channel = make_channel(cfg)
    if not task.get("record"):
        return metrics(run(cfg, channel=channel, keep="scalars"))
    from ..record.files import write_run
    from ..record.recorder import Recorder
    from ..record.writer import RecordingError
    with tempfile.TemporaryDirectory(prefix="cosim-sweep-run-") as tmp:
        recorder = Recorder(Path(tmp) / "run.rrd", cfg, channel=channel)
        note, result = "", None
        try:
            result = run(cfg, channel=channel, on_period=recorder.period, keep="scalars")
            recorder.finish(result, channel)
        except RecordingError as err:
            note = f"recording failed: {err}"
        finally:
            try:
                recorder.close()
            except RecordingError as err:
                note = f"recording failed: {err}"
        if result is None:                  # the recording stopped the run itself
            return {"verdict": "failed", "message": note}
        write_run(result, Path(tmp))
        row = metrics(result)
        if note:
            row["message"] = "; ".join(m for m in (row["message"], note) if m)
        row["_files"] = {p.name: p.read_bytes() for p in Path(tmp).iterdir() if p.is_file()}
    return row


def run_point(task: dict[str, Any]) -> dict[str, Any]:
    """The row of one point (never raises for what happens inside the run)."""
    from .worker import single_threaded
    single_threaded()
    t0 = time.perf_counter()
    try:
        row = _run(task)
    except _failures() as err:
        row = {"verdict": "failed", "message": str(err)}
    except Exception as err:  # noqa: BLE001 - a crash of one point is that point's row
        row = {"verdict": "crashed", "message": f"{type(err).__name__}: {err}"}
    row["wall_s"] = time.perf_counter() - t0
    for key, (name, digest, _) in task.get("files", {}).items():     # say the user's path, not the worker's copy
        row["message"] = row.get("message", "").replace(str(shipped_path(name, digest)), task["values"][key])
    return {**row, **stamp()}


def stamp() -> dict[str, Any]:
    """Where and when a row was made, and with which package versions."""
    return {"worker": f"{socket.gethostname()}:{os.getpid()}",
            "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), **version_columns()}


def crashed_row(task: dict[str, Any], error: BaseException) -> dict[str, Any]:
    """The row of a point whose task did not return: the worker died under it, or the engine failed it."""
    return {"verdict": "crashed", "message": f"{type(error).__name__}: {error}",
            **stamp(), "worker": None}
