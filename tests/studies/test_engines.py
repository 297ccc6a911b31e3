"""``cosim reproduce`` and ``cosim figures`` on an engine: the runs are planned, filled on the engine in two waves,
and give the same report, JSON and CSVs as one at a time in this process, on any worker count and engine."""
import json
from pathlib import Path

import pytest

from cosim import resolve
from cosim.cli import main as cli  # the command as a user types it
from cosim.studies import figures
from cosim.studies.reproduce import claims
from cosim.studies.reproduce.report import render
from cosim.studies.runs import Record, RunCache, l1_loop, run_variant
from cosim.sweep.pool import ProcessPool

ROOT = Path(__file__).resolve().parents[2]
BASE = {"plant.model": "exact", "channel.enabled": False}
CSVS = ["fig2_l1.csv", "fig2_l2.csv", "fig3.csv", "fig4.csv"]


class InProcess:
    """An engine that runs every item here, in order, and counts them (``map`` as ``cosim.sweep.engine``)."""

    name = "in process"

    def __init__(self):
        self.items = []

    def map(self, fn, items, on_error=None):
        for i, item in enumerate(items):
            self.items.append(item)
            try:
                value = fn(item)
            except Exception as err:  # noqa: BLE001 - as the engines do with on_error
                if on_error is None:
                    raise
                value = on_error(item, err)
            yield i, value


def quick_report(engine=None):
    rep = claims.build_report(resolve("paper", overrides=BASE), resolve("paper-step", overrides=BASE),
                                 quick=True, quiet=True, engine=engine)
    return render(rep), json.dumps(rep.to_json(), ensure_ascii=False), rep


@pytest.fixture(scope="module")
def sequential():
    return quick_report()


@pytest.mark.parametrize("workers", [1, 2])
def test_the_quick_report_is_the_same_on_a_pool_as_one_run_at_a_time(sequential, workers):
    with ProcessPool(workers) as pool:
        text, data, rep = quick_report(pool)
    assert text == sequential[0] and data == sequential[1]
    assert rep.runs == sequential[2].runs == 26


def test_every_run_the_report_reads_is_planned(sequential):
    """The plan covers what the claims read: every run goes through the engine, none runs later in ``get``."""
    engine = InProcess()
    text, data, rep = quick_report(engine)
    assert (text, data) == sequential[:2]
    assert len(engine.items) == rep.runs
    # the trunc-history runs come in the second wave, after the ℓ1 runs whose groups they follow
    variants = [v for _, v, _ in engine.items]
    first = variants.index("trunc-history")
    assert set(variants[first:]) == {"trunc-history"} and all(s is not None for *_, s in engine.items[first:])


def test_the_full_plan_has_the_committed_reports_runs():
    """The full report's plan, deduplicated, is the runs the committed docs/reproduction.json counted."""
    committed = json.loads((ROOT / "docs" / "reproduction.json").read_text())
    plan = claims.plan_report(resolve("paper", overrides=BASE), resolve("paper-step", overrides=BASE))
    assert len(RunCache().pending(plan.requests)) == committed["runs"]


def test_a_run_that_fails_on_the_engine_fails_where_it_is_read(tmp_path):
    """The report's FMU cross-check keeps its error text: the engine's error is raised again by ``get``."""
    (tmp_path / "broken.fmu").write_bytes(b"not a zip file")
    bad = l1_loop(resolve("paper", overrides={**BASE, "plant.model": "fmu", "plant.fmu": str(tmp_path / "broken.fmu")}))
    with pytest.raises(Exception) as direct:
        run_variant((bad, "plain", None))
    with ProcessPool(1) as pool:
        cache = RunCache(engine=pool)
        cache.fill([(bad, "plain"), (bad, "trunc-history")])
        for variant in ("plain", "trunc-history"):    # the truncated loop needs the failed ℓ1 run's groups
            with pytest.raises(type(direct.value)) as err:
                cache.get(bad, variant)
            assert str(err.value) == str(direct.value)
    assert cache.runs == 0


def test_a_filled_cache_is_what_get_computes():
    cfg = resolve("paper", overrides={**BASE, "sim.periods": 20})
    requests = [(cfg, "plain"), (cfg, "trunc-history"), (cfg, "trunc-shadow")]
    lazy, filled = RunCache(), RunCache(engine=InProcess())
    filled.fill(requests)
    for c, v in requests:
        a, b = lazy.get(c, v), filled.get(c, v)
        assert isinstance(b, Record) and repr(a) == repr(b)
    assert lazy.runs == filled.runs == 3


def test_figures_csvs_are_the_same_on_a_pool(tmp_path):
    cfg = resolve("paper", overrides=BASE)
    figures.make_figures(cfg, tmp_path / "here", quick=True, quiet=True)
    with ProcessPool(2) as pool:
        figures.make_figures(cfg, tmp_path / "pool", quick=True, quiet=True, engine=pool)
    for name in CSVS:
        assert (tmp_path / "pool" / name).read_bytes() == (tmp_path / "here" / name).read_bytes(), name


def test_reproduce_on_dask_local_writes_the_same_report(tmp_path, capsys):
    """The command's engines: the default pool, ``--workers 1`` and ``--dask local``; only the printed line differs."""
    outs = {}
    for name, flags in (("pool", []), ("one", ["--workers", "1"]), ("dask", ["--dask", "local", "--workers", "2"])):
        out = tmp_path / name / "reproduction.md"
        assert cli(["reproduce", "--quick", "--quiet", "--out", str(out), *flags]) == 0
        printed = capsys.readouterr().out.splitlines()[0]
        assert printed.startswith("cosim reproduce: 26 runs in ") and " s on " in printed
        outs[name] = [out.read_text().replace(str(out), "OUT"), out.with_suffix(".json").read_text().replace(str(out), "OUT")]
    assert "on LocalCluster, 2 worker threads" in printed
    assert outs["pool"] == outs["one"] == outs["dask"]
