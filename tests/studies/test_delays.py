"""The delay study (cosim/studies/delays.py, `cosim delays`) and its committed report docs/delays.md.

The report's tables must be the CSV beside it (mean, min, max over the seeds), a few of its cells must be
what the code computes now, and a quick run must write all three files with findings that follow from
its own numbers.
"""
from __future__ import annotations

import csv
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from cosim import resolve
from cosim.cli import main as cli
from cosim.studies.delays import VARIANTS, overrides

DOCS = Path(__file__).resolve().parents[2] / "docs"


def csv_cells(path: Path) -> dict[tuple[str, str, str], list[float]]:
    cells = defaultdict(list)
    for row in csv.DictReader(path.open()):
        cells[(row["sweep"], row["value"], row["variant"])].append(float(row["rms"]))
    return cells


def test_report_tables_are_the_csv():
    cells = csv_cells(DOCS / "delays.csv")
    text = (DOCS / "delays.md").read_text()
    n_seeds = len(next(iter(cells.values())))
    assert n_seeds >= 5
    checked = 0
    for sweep, value, variant in cells:
        rms = cells[(sweep, value, variant)]
        want = f"{np.mean(rms):.4g} [{min(rms):.4g}, {max(rms):.4g}]"
        assert want in text, (sweep, value, variant, want)
        checked += 1
    assert checked == len(cells) >= 60


@pytest.mark.parametrize("sweep, value, variant", [("rate", "2000", "none"), ("rate", "2000", "action"),
                                                    ("delay", "0.785398", "period")])
def test_report_cells_are_what_the_code_computes(sweep, value, variant):
    """1e-7 relative: the CSV keeps 10 digits, and these runs' RMS moves by ~4e-10 for a 1e-10 relative change
    of their inputs (measured), so last-digit differences between CPUs (~1e-15 here) stay 1e8 below it."""
    from cosim.loop import run
    cells = csv_cells(DOCS / "delays.csv")
    base = resolve("paper")
    v = float(value)
    cfg = base.replace(**overrides(sweep, v, variant), **{"sim.seed": 0})
    assert run(cfg).rms == pytest.approx(cells[(sweep, value, variant)][0], rel=1e-7)


def test_quick_study_writes_and_its_findings_follow_from_its_numbers(tmp_path):
    assert cli(["delays", "--quick", "--no-fmu", "--quiet", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader((tmp_path / "delays.csv").open()))
    assert len(rows) == (3 + 3) * len(VARIANTS)
    md = (tmp_path / "delays.md").read_text()
    assert (tmp_path / "delays.png").stat().st_size > 20_000
    none = {(r["sweep"], r["value"]): float(r["rms"]) for r in rows if r["variant"] == "none"}
    # "the RMS error grows from A to B": A is the undelayed point, B the worst of the sweep
    m = re.search(r"\*\*Link rate, uncompensated:\*\* the RMS error grows from ([\d.e-]+) to ([\d.e-]+)", md)
    rate = [v for (s, _), v in none.items() if s == "rate"]
    assert float(m.group(1)) == pytest.approx(none[("rate", "inf")], rel=1e-3)
    assert float(m.group(2)) == pytest.approx(max(rate), rel=1e-3)
    # the ideal link and zero delay are the paper's run for every variant
    zero = [float(r["rms"]) for r in rows if r["value"] in ("inf", "0")]
    assert max(zero) - min(zero) < 1e-12
