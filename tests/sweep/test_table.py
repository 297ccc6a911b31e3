"""The results table: Parquet rewritten atomically with a CSV twin, readable at every moment, resumed by hash,
the CSV made the Parquet table's twin again when they disagree, one sweep per directory."""
from __future__ import annotations

import csv

import pandas as pd
import pyarrow as pa
import pytest

from cosim.sweep import table as table_mod
from cosim.sweep.table import Table, TableError

SCHEMA = pa.schema([("point", pa.int64()), ("config_hash", pa.string()), ("control.mu", pa.float64()),
                    ("verdict", pa.string()), ("rms", pa.float64())])


def row(i: int) -> dict:
    return {"point": i, "config_hash": f"h{i:03d}", "control.mu": 0.001 * (i + 1), "verdict": "ok",
            "rms": 0.1 + i / 100}


def csv_rows(out):
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_rows_reach_both_files_and_pandas_reads_the_table(tmp_path):
    out = tmp_path / "out"
    with Table(out, SCHEMA) as t:
        for i in range(5):
            t.add(row(i))
        assert len(csv_rows(out)) == 5                       # the CSV has each row at once
    df = pd.read_parquet(out / "results.parquet")
    assert list(df["point"]) == [0, 1, 2, 3, 4] and df["rms"].tolist() == [row(i)["rms"] for i in range(5)]
    assert list(df.columns) == SCHEMA.names
    assert [r["config_hash"] for r in csv_rows(out)] == list(df["config_hash"])
    assert float(csv_rows(out)[1]["control.mu"]) == 0.002                     # floats written exactly


def test_the_parquet_file_is_complete_whenever_it_is_read(tmp_path, monkeypatch):
    monkeypatch.setattr(table_mod, "FLUSH_S", 0.0)           # a rewrite after every row
    out = tmp_path / "out"
    with Table(out, SCHEMA) as t:
        for i in range(20):
            t.add(row(i))
            assert len(pd.read_parquet(out / "results.parquet")) == i + 1
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize("where", ["during the write", "after the file was replaced"])
def test_a_ctrl_c_inside_a_flush_writes_no_row_twice(tmp_path, monkeypatch, where):
    """Ctrl-C lands while a flush rewrites the file (seen under load on the Dask engine: rows 2-4 twice):
    the closing flush writes every row exactly once."""
    import pyarrow.parquet as pq
    monkeypatch.setattr(table_mod, "FLUSH_S", 0.0)
    write, calls = pq.write_table, []

    def interrupted(table, path, *a, **kw):
        calls.append(1)
        if len(calls) == 3:
            if where == "after the file was replaced":
                write(table, path, *a, **kw)
            raise KeyboardInterrupt
        return write(table, path, *a, **kw)
    monkeypatch.setattr(pq, "write_table", interrupted)
    out = tmp_path / "out"
    t = Table(out, SCHEMA)
    with pytest.raises(KeyboardInterrupt):
        for i in range(5):
            t.add(row(i))
    t.close()
    assert list(pd.read_parquet(out / "results.parquet")["point"]) == [0, 1, 2]
    assert [r["point"] for r in csv_rows(out)] == ["0", "1", "2"]


def test_reopening_resumes_and_deleted_rows_are_gone_from_both_files(tmp_path):
    out = tmp_path / "out"
    with Table(out, SCHEMA) as t:
        for i in range(6):
            t.add(row(i))
    with Table(out, SCHEMA) as t:
        assert t.hashes == {f"h{i:03d}" for i in range(6)} and t.rows == 6
    df = pd.read_parquet(out / "results.parquet")
    df[~df["point"].isin([1, 4])].to_parquet(out / "results.parquet")    # pandas keeps its index as a column
    with Table(out, SCHEMA) as t:
        assert t.hashes == {f"h{i:03d}" for i in (0, 2, 3, 5)}
        assert [r["point"] for r in csv_rows(out)] == ["0", "2", "3", "5"]   # the CSV follows the table
        t.add(row(1))
    df = pd.read_parquet(out / "results.parquet")
    assert sorted(df["point"]) == [0, 1, 2, 3, 5] and list(df.columns) == SCHEMA.names
    assert len(csv_rows(out)) == 5


def test_a_new_column_joins_the_table_and_old_rows_keep_theirs(tmp_path):
    out = tmp_path / "out"
    with Table(out, SCHEMA) as t:
        t.add(row(0))
    wider = SCHEMA.append(pa.field("sim.seed", pa.int64()))
    with Table(out, wider) as t:
        t.add({**row(1), "sim.seed": 7})
    df = pd.read_parquet(out / "results.parquet")
    assert df["sim.seed"].isna().tolist() == [True, False] and df["sim.seed"].iloc[1] == 7
    assert list(csv_rows(out)[0]) == wider.names


def test_one_sweep_per_directory(tmp_path):
    with Table(tmp_path / "out", SCHEMA):
        with pytest.raises(TableError, match="in use by another sweep"):
            Table(tmp_path / "out", SCHEMA)
    Table(tmp_path / "out", SCHEMA).close()                  # released on close


def test_an_unreadable_table_is_said(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "results.parquet").write_text("not parquet")
    with pytest.raises(TableError, match="cannot be read"):
        Table(tmp_path / "out", SCHEMA)
