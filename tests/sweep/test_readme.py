"""README.md's "Sweeps" section does what it says: its spec, its command and its pandas line, as written."""
from __future__ import annotations

import re

import pandas as pd

from cosim.cli import main

from .helpers import ROOT

SECTION = (ROOT / "README.md").read_text().split("## Sweeps\n", 1)[1].split("\n## ", 1)[0]


def block(lang: str, n: int = 0) -> str:
    return re.findall(rf"```{lang}\n(.*?)```", SECTION, re.S)[n]


def test_the_readme_sweep_runs_as_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweep.toml").write_text(block("toml"))
    command = block("sh").splitlines()[0].split("#")[0].split()
    assert command[:2] == [".venv/bin/cosim", "sweep"]
    assert main([*command[1:], "--quiet"]) == 0
    scope: dict = {}
    exec(block("python"), scope)                                   # the pandas one-liner
    df: pd.DataFrame = scope["df"]
    text = re.sub(r"\s+", " ", SECTION)
    n = int(re.search(r"The (\d+) points give \1 rows", text).group(1))
    assert len(df) == n and df["config_hash"].is_unique and (df["verdict"] == "ok").all()
    named = re.findall(r"`([a-z_.]+)`", text.split("give", 1)[1].split("The whole spec", 1)[0])
    assert [c for c in named if c not in df.columns] == []          # every column the README names is there
    assert sorted(df["control.mu"].unique()) == [0.0005, 0.001, 0.002, 0.004, 0.008]
    recorded = df[df["recording"].notna()]
    assert len(recorded) == 2 and set(recorded["control.mu"]) == {0.002} and set(recorded["sim.seed"]) == {1}
    assert all((tmp_path / "out" / "sweep" / r / "run.rrd").is_file() for r in recorded["recording"])
