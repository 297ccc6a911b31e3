"""A study's per-configuration summary as CSV: floats written to a fixed number of significant digits, and
read back to exactly those values, so a report rendered from the file says what the file says."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Collection, Sequence


def write(rows: Sequence[dict[str, Any]], columns: Sequence[str], path: Path, digits: int) -> Path:
    """``rows`` under ``columns`` to ``path``; None is an empty cell."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else (f"{r[k]:.{digits}g}" if isinstance(r[k], float) else r[k]))
                        for k in columns})
    return path


def read(path: Path, columns: Sequence[str], text: Collection[str] = (),
         integers: Collection[str] = ()) -> list[dict[str, Any]]:
    """``write``'s file back: ``text`` columns as written, the others None when empty, else int or float."""
    with path.open(newline="") as f:
        return [{k: (r[k] if k in text else None if r[k] == "" else int(r[k]) if k in integers else float(r[k]))
                 for k in columns} for r in csv.DictReader(f)]
