"""``cosim reproduce --quick``: the table's values are what direct computations give."""

import numpy as np
import pytest

from cosim.cli import main as cli  # the command as a user types it
from cosim import resolve, run
from cosim.studies.reproduce import claims
from cosim.assemble import reference_function
from cosim.studies.stability.l2 import L2LoopMap, critical_mu2

BASE = {"plant.model": "exact", "channel.enabled": False}




@pytest.fixture(scope="module")
def report(tmp_path_factory):
    path = tmp_path_factory.mktemp("reproduce") / "reproduction.md"
    assert cli(["reproduce", "--quick", "--quiet", "--out", str(path)]) == 0
    return path.read_text()


def row(text, claim):
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {claim} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_plus_minus_is_the_population_standard_deviation():
    assert claims.pm([1.0, 2.0, 3.0]) == f"2 ± {np.std([1.0, 2.0, 3.0], ddof=0):.2g}" == "2 ± 0.82"
    assert claims.pm([5.0]) == "5"


def test_the_json_beside_the_report_holds_its_cells(report, tmp_path_factory):
    import json
    path = next(tmp_path_factory.getbasetemp().glob("reproduce*/reproduction.json"))
    data = json.loads(path.read_text())
    assert data["std"] == "population (ddof = 0)" and list(data["readings"]) == ["preset", "grid closed"]
    for r in data["readings"].values():
        for claim, c in r["cells"].items():
            assert c["text"] in report and isinstance(c["holds"], (bool, type(None)))
    assert "runs in" not in report                   # the run time is printed, not part of the report


def test_table_has_every_claim_and_the_quick_readings(report):
    header = next(ln for ln in report.splitlines() if ln.startswith("| # |"))
    assert "preset" in header and "grid closed" in header
    for key in claims.PAPER:
        assert len(row(report, key)) == 3 + len(claims.QUICK_READINGS) + 1
    assert "cosim reproduce" in report and "figures/fig2.png" in report


def test_l2_crossing_matches_stability(report):
    cells = row(report, "4")
    for i, grid in enumerate(("open", "closed")):
        cfg = resolve("paper", overrides={**BASE, "basis.grid": grid})
        (c,) = critical_mu2(L2LoopMap(cfg))
        assert f"μ₂ = {c:.3g};" in cells[3 + i]
    assert cells[3].endswith("✓") and cells[4].endswith("✗")  # only the open grid gives the paper's 0.0005


def test_nonzeros_at_k50_match_a_fresh_run(report):
    cells = row(report, "2")
    for i, grid in enumerate(("open", "closed")):
        res = run(resolve("paper", overrides={**BASE, "basis.grid": grid}))
        assert cells[3 + i].startswith(f"{res.nonzeros[50]} of 201")


def test_reference_sparsity_matches_an_fft():
    cfg = resolve("paper", overrides=BASE)
    n = 1024
    t = np.arange(n) * (cfg["sim.period"] / n)
    X = np.fft.fft(reference_function(cfg)(t)) / n
    tol = 1e-9 * np.abs(X).max()
    parts = int(np.sum(np.abs(X.real) > tol) + np.sum(np.abs(X.imag) > tol))
    entries = int(np.sum(np.abs(X) > tol))
    c = claims.reference_coefficients(cfg)
    assert np.count_nonzero(c.real) + np.count_nonzero(c.imag) == parts
    assert np.count_nonzero(c) == entries


def test_report_values_match_direct_computation():
    base = resolve("paper", overrides=BASE)
    step = resolve("paper-step", overrides=BASE)
    rep = claims.build_report(base, step, quick=True, quiet=True)
    v = rep.cells["preset"]
    res = run(base.replace(**{"control.mu": 0.002}))
    assert v["2"].values["nonzeros_k50"] == [res.nonzeros[50]]
    l2 = run(base.replace(**{"control.method": "l2"}))
    assert (v["5"].values["min"], v["5"].values["max"]) == (min(l2.nonzeros), max(l2.nonzeros))
    s = run(step)
    assert v["7"].values["median"] == [float(np.median(s.nonzeros))]
    rms = {mu: run(base.replace(**{"control.mu": float(mu)})).rms for mu in rep.mus}
    assert v["1"].values["argmin"] == min(rms, key=rms.get)


def test_l2_optimum_matches_direct_computation():
    base = resolve("paper", overrides=BASE)
    rep = claims.build_report(base, resolve("paper-step", overrides=BASE), quick=True, quiet=True)
    loop = L2LoopMap(base)
    rms = {}
    for mu2 in rep.mus:
        res = run(base.replace(**{"control.method": "l2", "control.mu2": float(mu2)}))
        if res.verdict == "ok" and loop.spectral_radius(mu2) < 1:
            rms[mu2] = res.rms
    assert rep.cells["preset"]["1b"].values["argmin"] == min(rms, key=rms.get)


@pytest.mark.parametrize("overrides", [{}, {"basis.grid": "closed"}, {"control.cost_scale": "integral"}])
def test_the_loop_map_by_eigenvalues_is_the_controllers_gain(overrides):
    """L2LoopMap.F (GᵀG's eigenvalues once, O(nN) per μ₂) against F through l2_gain's solve, over the scan's range."""
    loop = L2LoopMap(resolve("paper", overrides={"plant.model": "exact", **overrides}))
    for mu2 in np.logspace(-8, 2, 11):
        F, ref = loop.F(mu2), loop.F_by_solve(mu2)
        assert np.max(np.abs(F - ref)) <= 1e-9 * max(1.0, np.max(np.abs(ref))), mu2
