"""A sweep's results table: ``DIR/results.parquet`` and its CSV twin ``DIR/results.csv``, one row per run,
keyed by the run's configuration hash (what makes a sweep resumable).

The Parquet file is rewritten whole and atomically (written beside, then ``os.replace``): a reader
(``pd.read_parquet("DIR/results.parquet")``) always sees a complete table, and a user drops rows by
rewriting it with pandas.  Rows reach it at most ``FLUSH_S`` apart and on ``close`` (which a Ctrl-C
reaches too), so a 10 000-row sweep rewrites it a few hundred times, not 10 000.  The CSV gets each row the
moment it arrives.  The Parquet file is the truth: on ``open``, a CSV that disagrees with it (a process
killed between two flushes, rows deleted from the Parquet file) is rewritten from it, and the points missing
from it run again.  A lock file keeps two sweeps from writing one directory.

The hash is of the configuration, not of the code: after a change to cosim that alters results, sweep into
a new directory (each row's ``version_*`` columns say which packages made it).
"""
from __future__ import annotations

import csv
import fcntl
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from ..atomic import replacing
from ..config import Config

#: configuration keys that name files: their contents are part of the hash, and they are shipped to
#: workers that do not share this machine's disk
FILE_KEYS = ("plant.fmu", "channel.signing_key_file")
PARQUET, CSV, LOCK = "results.parquet", "results.csv", ".lock"
#: the longest a completed row waits before it is in the Parquet file
FLUSH_S = 2.0
HASH_COLUMN = "config_hash"

_digests: dict[tuple, str] = {}


class TableError(RuntimeError):
    """The results directory cannot be used (locked by another sweep, an unreadable table)."""


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (cached by path, size and modification time)."""
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    if key not in _digests:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _digests[key] = h.hexdigest()
    return _digests[key]


def config_hash(cfg: Config) -> str:
    """A stable hash of the fully resolved configuration: every key's value (independent of dict order, of
    the config's source and of the engine) and the contents of the files it names (``FILE_KEYS``)."""
    files = {k: file_digest(cfg[k]) for k in FILE_KEYS if cfg[k]}
    text = json.dumps({"values": cfg.values, "files": files}, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cell(value: Any) -> Any:
    """A value as a table cell: lists and tables as JSON text, everything else as it is."""
    return json.dumps(value) if isinstance(value, (list, tuple, dict)) else value


def _csv_text(v: Any) -> str:
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)


class Table:
    """The results of one directory; ``add`` a row as each run finishes, ``close`` at the end (or on Ctrl-C).

    ``schema``: the columns of new rows (a ``pyarrow.Schema``); rows of an earlier sweep in the directory keep
    their columns, and the table holds the union."""

    def __init__(self, out: str | Path, schema):
        import pyarrow as pa
        import pyarrow.parquet as pq
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.out / LOCK, "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise TableError(f"{self.out} is in use by another sweep (it holds {self.out / LOCK})") from None
        self.parquet, self.csv_path = self.out / PARQUET, self.out / CSV
        old = None
        if self.parquet.exists():
            try:
                old = pq.read_table(self.parquet)
            except Exception as e:  # noqa: BLE001 - any reader error means the same to the user
                self.close()
                raise TableError(f"{self.parquet} cannot be read ({e}); move it away to start the sweep afresh") \
                    from None
            # a table rewritten by pandas carries its index and pandas' own metadata: rows, not those, are ours
            old = old.drop_columns([c for c in old.column_names if c.startswith("__index_level_")])
            old = old.replace_schema_metadata(None)
        self.schema = pa.unify_schemas([old.schema, schema], promote_options="permissive") if old else schema
        # (the rows in the Parquet file, the rows not yet in it): one attribute, replaced whole by ``flush``, so
        # that a Ctrl-C between two statements cannot leave a row in both (it would be written twice)
        self._state: tuple[Any, list[dict[str, Any]]] = (
            old.cast(pa.schema([self.schema.field(n) for n in old.column_names])) if old else None, [])
        self.hashes: set[str] = set(old.column(HASH_COLUMN).to_pylist()) if old and HASH_COLUMN in old.column_names \
            else set()
        self._last_flush = time.monotonic()
        self._sync_csv()
        self._csv = open(self.csv_path, "a", newline="")
        self._writer = csv.writer(self._csv)

    @property
    def table(self):
        """The rows written to the Parquet file (a pyarrow Table, or None)."""
        return self._state[0]

    @property
    def pending(self) -> list[dict[str, Any]]:
        """Rows in the CSV, not yet in the Parquet file."""
        return self._state[1]

    @property
    def rows(self) -> int:
        return (self.table.num_rows if self.table is not None else 0) + len(self.pending)

    def _sync_csv(self) -> None:
        """Make the CSV the Parquet table's twin, with this table's columns (rewritten atomically if not)."""
        header = self.schema.names
        want = self.table.column(HASH_COLUMN).to_pylist() if self.table is not None else []
        try:
            with open(self.csv_path, newline="") as f:
                reader = csv.reader(f)
                if next(reader, None) == header:
                    at = header.index(HASH_COLUMN)
                    have = [r[at] if len(r) == len(header) else None for r in reader]
                    if sorted(have) == sorted(want):
                        return
        except FileNotFoundError:
            pass
        with replacing(self.csv_path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for row in (self.table.to_pylist() if self.table is not None else []):
                w.writerow([_csv_text(row.get(c)) for c in header])

    def add(self, row: dict[str, Any]) -> None:
        """One completed run: into the CSV now, into the Parquet file within ``FLUSH_S``."""
        self._writer.writerow([_csv_text(row.get(c)) for c in self.schema.names])
        self._csv.flush()
        self.pending.append(row)
        self.hashes.add(row[HASH_COLUMN])
        if time.monotonic() - self._last_flush >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Rewrite the Parquet file with every row so far (atomically)."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        self._last_flush = time.monotonic()
        written, pending = self._state
        if not pending and self.parquet.exists():
            return
        new = pa.Table.from_pylist(pending, schema=self.schema)
        table = new if written is None else pa.concat_tables([written, new], promote_options="permissive")
        with replacing(self.parquet) as tmp:
            pq.write_table(table, tmp)
        self._state = (table, [])          # one store: interrupted before it, the next flush writes them again

    def close(self) -> None:
        """Flush and release the directory (safe to call twice)."""
        try:
            if getattr(self, "_writer", None) is not None:
                self.flush()
                self._csv.close()
                self._writer = None
        finally:
            if not self._lock.closed:
                self._lock.close()

    def __enter__(self) -> "Table":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_rows(out: str | Path) -> list[dict[str, Any]]:
    """Every row of the table in ``out`` (its ``results.parquet``) as a dict per run; NaN cells are None."""
    import math

    import pyarrow.parquet as pq
    path = Path(out) / PARQUET
    if not path.is_file():
        raise TableError(f"no sweep table at {path}: run the sweep first (`cosim sweep SPEC --out {out}`)")
    rows = pq.read_table(path).to_pylist()
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
