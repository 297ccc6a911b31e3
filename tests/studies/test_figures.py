"""``cosim figures``: every PNG and CSV is written, and the CSVs hold what fresh runs compute."""

import numpy as np
import pytest

from cosim.cli import main as cli  # the command as a user types it
from cosim import resolve, run
from cosim.studies import figures
from cosim.studies.stability.l2 import L2LoopMap

FILES = ["fig2.png", "fig3.png", "fig4.png", "fig2_l1.csv", "fig2_l2.csv", "fig3.csv", "fig4.csv"]




def fresh(**overrides):
    return run(resolve("paper", overrides={"plant.model": "exact", "channel.enabled": False, **overrides}))


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("figures")
    assert cli(["figures", "--quick", "--quiet", "--out", str(d)]) == 0
    return d


def test_writes_every_png_and_csv(out):
    for name in FILES:
        data = (out / name).read_bytes()
        assert len(data) > 100, name
        if name.endswith(".png"):
            assert data[:8] == b"\x89PNG\r\n\x1a\n"
        else:
            assert len(figures.read_csv(out / name)) >= 4


def test_fig2_l1_rows_match_fresh_runs(out):
    rows = figures.read_csv(out / "fig2_l1.csv")
    assert {float(r["mu"]) for r in rows} == set(figures.QUICK_SWEEP)
    for mu in (1e-3, 1e-1):
        row = next(r for r in rows if float(r["mu"]) == mu and r["seed"] == "0")
        res = fresh(**{"control.mu": mu, "sim.seed": 0})
        assert row["verdict"] == res.verdict
        assert float(row["rms"]) == pytest.approx(res.rms, rel=1e-12)
        assert float(row["average_sparsity"]) == pytest.approx(res.average_sparsity, rel=1e-12)


def test_fig2_l2_rows_match_fresh_runs_and_stability(out):
    rows = figures.read_csv(out / "fig2_l2.csv")
    cfg = resolve("paper", overrides={"plant.model": "exact", "channel.enabled": False})
    loop = L2LoopMap(cfg)
    for mu2 in (1e-4, 2e-3):
        row = next(r for r in rows if float(r["mu2"]) == mu2)
        res = fresh(**{"control.method": "l2", "control.mu2": mu2})
        assert row["verdict"] == res.verdict
        assert float(row["rms"]) == pytest.approx(res.rms, rel=1e-12)
        assert float(row["rho"]) == pytest.approx(loop.spectral_radius(mu2), rel=1e-12)
    # the diverging run lies where ρ(F) ≥ 1
    assert all((r["verdict"] == "unstable") == (float(r["rho"]) >= 1) for r in rows)


def test_fig3_and_fig4_match_fresh_runs(out):
    l1 = fresh()
    l2 = fresh(**{"control.method": "l2"})
    f3 = figures.read_csv(out / "fig3.csv")
    M = 50
    for m in (5, -10, 20):
        row = next(r for r in f3 if int(r["m"]) == m)
        assert float(row["abs_theta_l1"]) == pytest.approx(abs(l1.theta[50][m + M]), rel=1e-12, abs=1e-15)
        assert float(row["abs_theta_l2"]) == pytest.approx(abs(l2.theta[50][m + M]), rel=1e-12)
    kept = sum(int(r["kept_by_truncated_l2"]) for r in f3)
    assert kept == np.count_nonzero(l1.theta[50])  # as many entries as the ℓ1 vector (conjugate pairs)
    f4 = figures.read_csv(out / "fig4.csv")
    assert len(f4) == len(l1.error_sq)
    for k in (0, 30, 100):
        assert float(f4[k]["e_db_l1"]) == pytest.approx(l1.error_db[k], rel=1e-12)
        assert float(f4[k]["e_db_l2"]) == pytest.approx(l2.error_db[k], rel=1e-12)
        assert float(f4[k]["nonzeros_l1"]) == l1.nonzeros[k]
    trunc = run(resolve("paper", overrides={"plant.model": "exact", "channel.enabled": False,
                                            "control.method": "l2-truncated", "control.truncation": "history"}))
    assert float(f4[60]["e_db_l2_truncated"]) == pytest.approx(trunc.error_db[60], rel=1e-12)


def test_unstable_intervals_end_at_the_crossing():
    mus = np.logspace(-4, -1, 50)
    rho = np.where(mus < 5e-4, 2.0, 0.5)
    assert figures.unstable_intervals(mus, rho, [4.9e-4]) == [(1e-4, 4.9e-4)]
