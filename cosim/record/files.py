"""Run directory files: ``summary.json`` and the per-period table ``periods.csv``.

Each file is written to a temporary name and renamed into place, so a reader never sees a
half-written file; a run that failed half-way still writes what it completed, with its verdict.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Iterator

import numpy as np

from ..atomic import replacing, write_text
from ..results import Result

PERIOD_COLUMNS = ["k", "error_l2", "error_db", "nonzeros", "groups", "state_norm", "controller_us"]


def atomic_write(path: Path, text: str) -> None:
    write_text(path, text)


def period_columns(result: Result) -> list[str]:
    """The header of ``periods.csv``: the loop's columns, the timing and the channel's (when present)."""
    columns = list(PERIOD_COLUMNS)
    if result.timing:
        columns += list(result.timing[0]._fields)
    return columns + list(result.extra.get("period_columns", {}))


def period_rows(result: Result) -> Iterator[list]:
    """One row per completed period, in ``period_columns`` order, made as it is written (a long run's
    table is never held in memory twice)."""
    err = np.sqrt(np.array(result.error_sq))
    db = result.error_db
    extra = list(result.extra.get("period_columns", {}).values())
    for k in range(result.periods):
        row = [k, float(err[k]), float(db[k]), result.nonzeros[k], result.groups[k],
               float(np.linalg.norm(result.x[k])), result.controller_us[k]]
        if result.timing:
            row += list(result.timing[k]) if k < len(result.timing) else [None] * len(result.timing[0])
        yield row + [col[k] if k < len(col) else None for col in extra]


def write_run(result: Result, out_dir: Path) -> dict[str, Path]:
    """Write summary.json and periods.csv into ``out_dir`` (created); returns the paths."""
    return {"summary": write_summary(result, out_dir), "periods": write_periods(result, out_dir)}


def write_summary(result: Result, out_dir: Path) -> Path:
    """``out_dir/summary.json`` (the directory created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    summary.pop("period_columns", None)
    path = out_dir / "summary.json"
    atomic_write(path, json.dumps(summary, indent=2, default=_jsonable) + "\n")
    return path


def write_periods(result: Result, out_dir: Path) -> Path:
    """``out_dir/periods.csv`` (the directory created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "periods.csv"
    with replacing(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(period_columns(result))
        writer.writerows(period_rows(result))
    return path


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")
