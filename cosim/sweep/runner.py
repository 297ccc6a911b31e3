"""A sweep from its points to its table: the points whose configuration hash is not in the table yet run on an
engine, and each row is written the moment it arrives (``run_sweep``).

The engine starts only when there is something to run, after the table is open (so a directory in use or a
table that cannot be read is said before a cluster starts).  Files the configurations name (``FILE_KEYS``)
reach workers that do not share this disk as bytes, shared once per file.  A recorded point's files (its
``run.rrd``, ``summary.json``, ``periods.csv``) come back with its row and are written under
``DIR/runs/<point>-<hash>/``.  Ctrl-C stops the engine and keeps every row that arrived.
"""
from __future__ import annotations

import contextlib
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from ..atomic import write_bytes
from .base import Engine
from .point import ROW_FIELDS, crashed_row, run_point, version_columns
from .spec import Point
from .table import FILE_KEYS, HASH_COLUMN, Table, cell, file_digest
from .worker import sigint_ignored

RUNS = "runs"


@dataclass
class Outcome:
    """What a sweep did: points in the spec, already in the table, run now (by verdict), interrupted?"""
    points: int
    skipped: int = 0
    ran: int = 0
    verdicts: Counter = field(default_factory=Counter)
    interrupted: bool = False
    rows: int = 0
    wall_s: float = 0.0
    engine: str = ""
    to_run: int = 0


def schema(points: list[Point]):
    """The table's columns: point, config_hash, one per axis key (typed by its values), the row's fields."""
    import pyarrow as pa
    fields = [pa.field("point", pa.int64()), pa.field(HASH_COLUMN, pa.string())]
    for key in (points[0].axes if points else {}):
        try:
            t = pa.array([cell(p.axes[key]) for p in points]).type
        except (pa.ArrowInvalid, pa.ArrowTypeError):     # values of mixed kinds ("measured" or seconds)
            t = pa.string()
        fields.append(pa.field(key, pa.string() if pa.types.is_null(t) else t))
    fields += [pa.field(k, pa.type_for_alias(t)) for k, t in ROW_FIELDS.items()]
    fields += [pa.field(k, pa.string()) for k in version_columns()]
    return pa.schema(fields)


def _axis_cell(value: Any, type_) -> Any:
    import json

    import pyarrow as pa
    value = cell(value)
    return json.dumps(value) if pa.types.is_string(type_) and not isinstance(value, str) and value is not None \
        else value


def tasks(points: list[Point], engine: Engine) -> Iterator[dict[str, Any]]:
    """The task of each point (``cosim.sweep.point``): its values, and the files it names for the workers."""
    shared: dict[str, Any] = {}
    for p in points:
        files: dict[str, list] = {}
        for key in FILE_KEYS:
            path = p.config[key]
            if not path or engine.shares_files:    # workers that share this disk and directory read the path
                continue
            digest = file_digest(path)
            if digest not in shared:
                shared[digest] = engine.share(Path(path).read_bytes())
            files[key] = [Path(path).name, digest, shared[digest]]
        yield {"values": dict(p.config.values), "source": p.config.source, "record": p.record, "files": files}


def _write_files(out: Path, p: Point, files: dict[str, bytes]) -> str:
    rel = Path(RUNS) / f"{p.index:05d}-{p.hash}"
    (out / rel).mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        write_bytes(out / rel / name, data)
    return str(rel)


def run_sweep(points: list[Point], out: str | Path, engine: Engine | Callable[[], Engine],
              progress: Callable[[int, int], None] | None = None,
              on_plan: Callable[[Outcome], None] | None = None) -> Outcome:
    """Run the points not yet in ``out``'s table on ``engine`` (an ``Engine``, or a function that makes one:
    then it is started only if something runs, and closed here), writing each row as it arrives.

    ``on_plan(outcome)`` is called once the table is read (points, skipped, to_run, engine), before any run;
    ``progress(done, total)`` after each row.  Ctrl-C ends it early with ``interrupted`` set."""
    t0 = time.perf_counter()
    out = Path(out)
    outcome = Outcome(points=len(points))
    table = Table(out, schema(points))
    try:
        todo = [p for p in points if p.hash not in table.hashes]
        outcome.skipped, outcome.to_run = len(points) - len(todo), len(todo)
        types = {f.name: f.type for f in table.schema}
        owned = not isinstance(engine, Engine)
        eng = None
        try:
            if todo:
                eng = engine() if owned else engine
            outcome.engine = eng.name if eng else ""
            if on_plan:
                on_plan(outcome)
            if progress and todo:
                progress(0, len(todo))
            if eng is not None:
                # a list: an engine that batches sizes its batches by how many there are
                with contextlib.closing(eng.map(run_point, list(tasks(todo, eng)), on_error=crashed_row)) as results:
                    for i, metrics in results:
                        p = todo[i]
                        files = metrics.pop("_files", None)
                        row = {"point": p.index, HASH_COLUMN: p.hash,
                               **{k: _axis_cell(v, types[k]) for k, v in p.axes.items()}, **metrics}
                        if files:
                            row["recording"] = _write_files(out, p, files)
                        table.add(row)
                        outcome.ran += 1
                        outcome.verdicts[row["verdict"]] += 1
                        if progress:
                            progress(outcome.ran, len(todo))
        except KeyboardInterrupt:
            outcome.interrupted = True
            if owned and eng is not None:
                eng.close(abort=True)
        except BaseException:
            if owned and eng is not None:
                eng.close(abort=True)
            raise
        else:
            if owned and eng is not None:
                eng.close()
    finally:
        with sigint_ignored():               # the table is closed whole, even on a second Ctrl-C
            table.close()
    outcome.rows = table.rows
    outcome.wall_s = time.perf_counter() - t0
    return outcome
