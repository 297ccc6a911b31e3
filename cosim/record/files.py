"""Run directory files: ``summary.json`` and the per-period table ``periods.csv``.

Each file is written to a temporary name and renamed into place, so a reader never sees a
half-written file; a run that failed half-way still writes what it completed, with its verdict.
"""
from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from ..results import Result

PERIOD_COLUMNS = ["k", "error_l2", "error_db", "nonzeros", "groups", "state_norm", "controller_us"]


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def period_rows(result: Result) -> list[dict]:
    err = np.sqrt(np.array(result.error_sq))
    db = result.error_db
    rows = []
    for k in range(result.periods):
        rows.append({"k": k, "error_l2": float(err[k]), "error_db": float(db[k]),
                     "nonzeros": result.nonzeros[k], "groups": result.groups[k],
                     "state_norm": float(np.linalg.norm(result.x[k])),
                     "controller_us": result.controller_us[k]})
        if k < len(result.timing):
            rows[-1].update(result.timing[k]._asdict())
    for extra in result.extra.get("period_columns", {}).items():
        name, values = extra
        for row, v in zip(rows, values):
            row[name] = v
    return rows


def write_run(result: Result, out_dir: Path) -> dict[str, Path]:
    """Write summary.json and periods.csv into ``out_dir`` (created); returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    summary.pop("period_columns", None)
    paths = {"summary": out_dir / "summary.json", "periods": out_dir / "periods.csv"}
    atomic_write(paths["summary"], json.dumps(summary, indent=2, default=_jsonable) + "\n")
    rows = period_rows(result)
    buf = io.StringIO()
    columns = list(rows[0]) if rows else PERIOD_COLUMNS
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(paths["periods"], buf.getvalue())
    return paths


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")
