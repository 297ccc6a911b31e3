"""Claim-by-claim reproduction report of the paper's Section 5 (``docs/reproduction.md``).

    cosim reproduce [PRESET | FILE.toml] [--set key=value ...] [--out docs/reproduction.md] [--seeds N] [--quick]

Every numerical claim of the paper is recomputed under each reading of the choices the paper leaves
open.  The readings vary **one choice at a time** from the configuration (default: the ``paper``
preset), plus the configuration itself — not the full cartesian product:

    preset · basis.grid = closed · control.start = cold · basis.kind = real ·
    metrics.nonzero_count = complex · control.cost_scale = sum · control.cost_scale = integral ·
    control.step = sampled

Runs use the exact LTI period map and the paper's ideal channel (``plant.model = exact``,
``channel.enabled = false``; ``--set`` overrides either).  Quantities that depend on the random
sampling are given as mean ± std over the seeds ``sim.seed`` … ``sim.seed + N − 1``; the L2
controller uses every grid point and is deterministic.  ``--quick`` checks the preset and the closed
grid only, with one seed and four μ values (a smoke test; the tests use it).

``plan_report`` lists the configurations of every reading and the runs their claims read; ``cosim
reproduce`` runs them on every local core first (``--workers``, ``--dask``), then the claims read them.

The claims (paper's value → what is computed):

1. optimal μ ≈ 0.002            → argmin over the μ sweep of the seed-mean RMS(e) of the ℓ1 loop
1b. optimal μ₂ ≈ 0.0005         → argmin over the same sweep of RMS(e) of the (stable) L2 loop
2. 8 of 101 nonzeros at k = 50  → ‖θ[50]‖₀ of the ℓ1 loop at μ = ``control.mu``
3. ‖r_k‖₀ = 8                   → nonzero coefficients of r projected onto the basis (exact inner products)
4. L2 unstable for μ₂ < 0.0005  → where ρ(F(μ₂)) crosses 1 (``cosim.studies.stability.l2``), and L2 runs at
                                  μ₂ = 0.0004 and 0.0005
5. ‖θ₂[k]‖₀ = 101 for all k     → min–max over k of ‖θ₂[k]‖₀ of the L2 loop at μ₂ = ``control.mu2``
6. ℓ1 beats truncated L2        → RMS(e) and mean over k of ‖e_k‖₂ (dB), ℓ1 vs truncated L2 with the
                                  ℓ1 run's sparsity history (6a, 6b) or an ℓ1 shadow (6c)
7. step reference gives sparse vectors → ℓ1 on the ``paper-step`` reference: median over k of ‖θ[k]‖₀
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ...model.basis import Basis
from ...config import Config
from ..defaults import REPRODUCE_SEEDS
from ..figures import QUICK_SWEEP, SWEEP
from ..runs import K_COEF, RunCache, l1_loop, l2_loop, planned_runs
from ...model.metrics import nonzeros

READINGS: list[tuple[str, dict[str, Any]]] = [
    ("preset", {}),
    ("grid closed", {"basis.grid": "closed"}),
    ("start cold", {"control.start": "cold"}),
    ("basis real", {"basis.kind": "real"}),
    ("count complex", {"metrics.nonzero_count": "complex"}),
    ("cost sum", {"control.cost_scale": "sum"}),
    ("cost integral", {"control.cost_scale": "integral"}),
    ("step sampled", {"control.step": "sampled"}),
]
QUICK_READINGS = READINGS[:2]
#: The full product of the four choices named in the brief (the other two stay at the preset).
PRODUCT: list[tuple[str, tuple[str, ...]]] = [
    ("basis.grid", ("open", "closed")), ("control.start", ("warm", "cold")),
    ("basis.kind", ("complex", "real")), ("metrics.nonzero_count", ("parts", "complex")),
]
MU_PAPER, MU2_PAPER, MU2_UNSTABLE_PROBE = 0.002, 0.0005, 0.0004
SPARSE_MEDIAN = 10          # claim 7: "sparse" = median ‖θ[k]‖₀ ≤ 10 (≈ N/10)
CROSSING_TOL = 0.10         # claim 4: the crossing within ±10 % of 0.0005
PAPER = {
    "1": ("optimal μ (argmin RMS over the μ sweep)", "μ ≈ 0.002"),
    "1b": ("optimal μ₂ for L2 (argmin RMS over the μ₂ sweep)", "μ₂ ≈ 0.0005"),
    "2": ("‖θ[50]‖₀ of ℓ1 at μ = 0.002", "8 of 101"),
    "3": ("‖r_k‖₀ (reference's own coefficients)", "8"),
    "4": ("L2 loop unstable for μ₂ below", "0.0005"),
    "5": ("‖θ₂[k]‖₀ of L2 at μ₂ = 0.0005, all k", "101"),
    "6a": ("ℓ1 beats truncated L2 (history): RMS(e)", "ℓ1 better"),
    "6b": ("ℓ1 beats truncated L2 (history): mean ‖e_k‖ dB", "ℓ1 better"),
    "6c": ("ℓ1 beats truncated L2 (shadow): RMS(e)", "ℓ1 better"),
    "7": ("step reference: sparse θ[k] (median ‖θ[k]‖₀)", "sparse"),
}


@dataclass
class Cell:
    text: str
    holds: bool | None
    values: dict[str, Any] = field(default_factory=dict)

    def render(self) -> str:
        mark = {True: " ✓", False: " ✗", None: ""}[self.holds]
        return f"{self.text}{mark}"


def pm(values: Sequence[float], fmt: str = ".3g") -> str:
    """"mean ± s" over the seeds, s the population standard deviation (ddof = 0), as the report states."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return format(float(v[0]), fmt)
    return f"{format(float(v.mean()), fmt)} ± {format(float(v.std()), '.2g')}"


def slots(cfg: Config) -> int:
    """How many numbers ‖θ‖₀ can count: N, or 2N − 1 for the parts of a conjugate-symmetric θ."""
    n = cfg.n_coeffs
    return 2 * n - 1 if cfg["basis.kind"] == "complex" and cfg["metrics.nonzero_count"] == "parts" else n


def reference_coefficients(cfg: Config, n_quad: int = 4096) -> np.ndarray:
    """⟨r, ψ_m⟩ for the configured basis: exact for r ∈ V_M (rectangle rule on n_quad > 2M points)."""
    from ...assemble import reference_function
    T = cfg["sim.period"]
    basis = Basis(T, cfg["basis.harmonics"], cfg["basis.kind"])
    t = np.arange(n_quad) * (T / n_quad)
    c = (T / n_quad) * (basis.evaluate(t).conj().T @ reference_function(cfg)(t))
    tol = 1e-9 * max(float(np.max(np.abs(c))), 1e-300)
    if np.iscomplexobj(c):
        return np.where(abs(c.real) > tol, c.real, 0.0) + 1j * np.where(abs(c.imag) > tol, c.imag, 0.0)
    return np.where(abs(c) > tol, c, 0.0)


def crossing(cfg: Config, loop=None) -> tuple[list[float], float, float]:
    """(crossings of ρ(F) = 1, ρ at 0.0004, ρ at 0.0005) for the configuration's grid and scaling (``loop``: its
    ``L2LoopMap``, if made already)."""
    from ..stability.l2 import L2LoopMap, critical_mu2
    loop = loop or L2LoopMap(cfg)
    return critical_mu2(loop), loop.spectral_radius(MU2_UNSTABLE_PROBE), loop.spectral_radius(MU2_PAPER)


# -- the claims under one reading -----------------------------------------------------------------
def seeded_l1(cfg: Config, seeds: Sequence[int]) -> list[Config]:
    return [l1_loop(cfg, seed=s) for s in seeds]


def requests(cfg: Config, step_cfg: Config, seeds: Sequence[int], mus: Sequence[float]) -> list[tuple[Config, str]]:
    """The runs ``evaluate`` reads for one reading (``RunCache.fill`` runs them first on an engine; a run left
    out here would run later, alone: ``tests/studies/test_engines.py`` checks that none is)."""
    seeded = seeded_l1(cfg, seeds)
    plain = [l1_loop(c, mu=mu) for mu in mus for c in seeded] + [l2_loop(cfg, m) for m in mus]
    plain += seeded + [l2_loop(cfg, MU2_UNSTABLE_PROBE), l2_loop(cfg, MU2_PAPER)] + seeded_l1(step_cfg, seeds)
    return [(c, "plain") for c in plain] + [(c, v) for v in ("trunc-history", "trunc-shadow") for c in seeded]


def evaluate(cache: RunCache, cfg: Config, step_cfg: Config, seeds: Sequence[int], mus: Sequence[float],
             loop=None) -> dict[str, Cell]:
    """Every claim's cell under one reading (``loop``: the reading's ``L2LoopMap``, if made already)."""
    conv = cfg["metrics.nonzero_count"]
    S = slots(cfg)
    cells: dict[str, Cell] = {}
    seeded = seeded_l1(cfg, seeds)

    # 1. optimal μ
    sweep = [[cache.get(l1_loop(c, mu=mu)) for c in seeded] for mu in mus]
    table = np.array([[r.rms for r in row] for row in sweep])
    ok = np.array([[r.completed for r in row] for row in sweep])
    mean = np.where(ok.all(axis=1), table.mean(axis=1), np.inf)
    i = int(np.argmin(mean))
    per_seed = [float(mus[j]) for j in np.argmin(np.where(ok, table, np.inf), axis=0)]
    at = [j for j, mu in enumerate(mus) if np.isclose(mu, MU_PAPER)]
    text = f"{mus[i]:g} (RMS {pm(table[i])})"
    if len(seeds) > 1:
        text += f"; per seed {min(per_seed):g}–{max(per_seed):g}"
    if at and at[0] != i:
        text += f"; RMS at 0.002: {pm(table[at[0]])}"
    cells["1"] = Cell(text, 0.001 <= mus[i] <= 0.004, {"argmin": float(mus[i]), "rms": table[i].tolist(),
                                                       "rms_at_paper": float(table[at[0]].mean()) if at else None,
                                                       "per_seed_argmin": per_seed})

    # 1b. optimal μ₂ of the L2 loop (deterministic: no random sampling)
    l2s = [cache.get(l2_loop(cfg, m)) for m in mus]
    from ..stability.l2 import L2LoopMap
    loop = loop or L2LoopMap(cfg)
    stable = [r.completed and loop.spectral_radius(float(m)) < 1.0 for m, r in zip(mus, l2s)]
    rms2 = np.array([r.rms if st else np.inf for r, st in zip(l2s, stable)])
    j = int(np.argmin(rms2))
    smallest_ok = min((m for m, st in zip(mus, stable) if st), default=None)
    text = f"{mus[j]:g} (RMS {rms2[j]:.3g})"
    if smallest_ok is not None and not np.isclose(smallest_ok, mus[j]):
        text += f"; smallest stable μ₂ {smallest_ok:g}: RMS {rms2[list(mus).index(smallest_ok)]:.3g}"
    cells["1b"] = Cell(text, 0.00025 <= mus[j] <= 0.001, {"argmin": float(mus[j]), "rms": float(rms2[j]),
                                                          "smallest_stable": smallest_ok})

    # 2. nonzeros at k = 50
    recs = [cache.get(c) for c in seeded]
    nz50 = [int(r.nonzeros(conv)[K_COEF]) if r.periods > K_COEF else -1 for r in recs]
    cells["2"] = Cell(f"{pm(nz50)} of {S}", all(n == 8 for n in nz50), {"nonzeros_k50": nz50, "slots": S})

    # 3. the reference's own coefficient vector
    c = reference_coefficients(cfg)
    n_ref = nonzeros(c, conv)
    where = np.flatnonzero(c) - (cfg["basis.harmonics"] if cfg["basis.kind"] == "complex" else 0)
    label = "m" if cfg["basis.kind"] == "complex" else "j"
    cells["3"] = Cell(f"{n_ref} ({label} = {', '.join(map(str, where))})", n_ref == 8,
                      {"nonzeros": n_ref, "positions": where.tolist()})

    # 4. the L2 stability boundary
    cross, rho_probe, rho_paper = crossing(cfg, loop)           # the map of 1b: one per reading
    l2_probe = cache.get(l2_loop(cfg, MU2_UNSTABLE_PROBE))
    l2_paper = cache.get(l2_loop(cfg, MU2_PAPER))
    near = len(cross) == 1 and abs(cross[0] / MU2_PAPER - 1.0) <= CROSSING_TOL
    runs_agree = l2_probe.verdict == "unstable" and l2_paper.completed
    where_c = ", ".join(f"{m:.3g}" for m in cross) or "none"
    cells["4"] = Cell(f"ρ(F) = 1 at μ₂ = {where_c}; runs at 0.0004 / 0.0005: {l2_probe.verdict} / {l2_paper.verdict}",
                      near and runs_agree, {"crossings": cross, "rho_0.0004": rho_probe, "rho_0.0005": rho_paper,
                                             "verdict_0.0004": l2_probe.verdict, "verdict_0.0005": l2_paper.verdict})

    # 5. L2 nonzeros for all k
    nz2 = l2_paper.nonzeros(conv)
    span = f"{nz2.min()}" if nz2.size and nz2.min() == nz2.max() else (f"{nz2.min()}–{nz2.max()}" if nz2.size else "–")
    text = f"{span} of {S} for all k" if l2_paper.completed else \
        f"{span} of {S} ({l2_paper.verdict} after {l2_paper.periods} periods)"
    cells["5"] = Cell(text, l2_paper.completed and bool(nz2.size) and nz2.min() == nz2.max() == 101,
                      {"min": int(nz2.min()) if nz2.size else None, "max": int(nz2.max()) if nz2.size else None,
                       "verdict": l2_paper.verdict})

    # 6. ℓ1 against truncated L2 at the same data size
    def compare(variant: str):
        tr = [cache.get(c, variant) for c in seeded]
        l1_rms = [r.rms for r in recs]
        l1_db = [float(np.mean(r.error_db)) for r in recs]
        stable = all(t.completed for t in tr)
        tr_rms = [t.rms for t in tr]
        tr_db = [float(np.mean(t.error_db)) for t in tr]
        return recs, tr, stable, l1_rms, l1_db, tr_rms, tr_db

    for key, variant in (("6a", "trunc-history"), ("6c", "trunc-shadow")):
        _, tr, stable, l1_rms, l1_db, tr_rms, tr_db = compare(variant)
        if not stable:
            bad = sum(not t.completed for t in tr)
            cells[key] = Cell(f"ℓ1 {pm(l1_rms)}; truncated L2 unstable ({bad}/{len(tr)} seeds)", True,
                              {"l1_rms": l1_rms, "trunc_verdicts": [t.verdict for t in tr]})
            if key == "6a":
                cells["6b"] = Cell(f"ℓ1 {pm(l1_db, '.1f')} dB; truncated L2 unstable", True, {"l1_db": l1_db})
            continue
        cells[key] = Cell(f"ℓ1 {pm(l1_rms)} vs {pm(tr_rms)}", float(np.mean(l1_rms)) < float(np.mean(tr_rms)),
                          {"l1_rms": l1_rms, "trunc_rms": tr_rms,
                           "trunc_avg_nonzeros": [float(np.mean(t.nonzeros(conv))) for t in tr]})
        if key == "6a":
            cells["6b"] = Cell(f"ℓ1 {pm(l1_db, '.1f')} vs {pm(tr_db, '.1f')} dB",
                               float(np.mean(l1_db)) < float(np.mean(tr_db)), {"l1_db": l1_db, "trunc_db": tr_db})

    # 7. the step reference
    steps = [cache.get(c) for c in seeded_l1(step_cfg, seeds)]
    med = [float(np.median(r.nonzeros(conv))) for r in steps]
    avg = [float(np.mean(r.nonzeros(conv))) for r in steps]
    k50 = [int(r.nonzeros(conv)[K_COEF]) if r.periods > K_COEF else -1 for r in steps]
    ok7 = all(r.completed for r in steps) and max(med) <= SPARSE_MEDIAN
    cells["7"] = Cell(f"median {pm(med)}, mean {pm(avg)}, k=50: {pm(k50)} of {S}", ok7,
                      {"median": med, "mean": avg, "k50": k50, "verdicts": [r.verdict for r in steps]})
    return cells


# -- the report ------------------------------------------------------------------------------------
@dataclass
class Report:
    readings: list[str]
    cells: dict[str, dict[str, Cell]]       # reading → claim → cell
    configs: dict[str, Config]
    seeds: list[int]
    mus: list[float]
    runs: int
    seconds: float
    command: str
    extra: dict[str, Any] = field(default_factory=dict)
    product: list[tuple[dict[str, str], dict[str, Cell]]] = field(default_factory=list)
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)   # reading → its keys

    def holds_under(self, claim: str) -> list[str]:
        return [r for r in self.readings if self.cells[r][claim].holds]

    def to_json(self) -> dict[str, Any]:
        """What the Markdown report shows, machine-readable (``docs/reproduction.json``): every cell's text,
        verdict and values, so other documents can quote the report's numbers and tests can check them.
        The run time is left out (it is the machine's, not the result's)."""
        def cell(c: Cell) -> dict[str, Any]:
            return {"text": c.text, "holds": _plain(c.holds), "values": _plain(c.values)}
        return {"command": self.command, "seeds": self.seeds, "std": "population (ddof = 0)", "mus": self.mus,
                "runs": self.runs, "readings": {r: {"overrides": self.overrides.get(r, {}),
                                                    "cells": {k: cell(c) for k, c in self.cells[r].items()}}
                                                for r in self.readings},
                "product": [{"overrides": ov, "holds": {k: _plain(c.holds) for k, c in cells.items()}}
                            for ov, cells in self.product],
                "extra": _plain(self.extra)}


def _plain(v: Any) -> Any:
    """JSON-native copy of a cell's values (numpy scalars and arrays to Python numbers and lists)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


@dataclass
class Plan:
    """What the report computes: its readings, μ sweep and seeds, each section's configurations, and the
    closed-loop runs they read."""

    readings: list[tuple[str, dict[str, Any]]]
    mus: list[float]
    seeds: list[int]
    sections: list[tuple[dict[str, Any], Config, Config]]   # (overrides, config, step config): readings, product
    requests: list[tuple[Config, str]]                       # (config, run variant) in the order they are read
    fmu_check: bool


def plan_report(base: Config, step_base: Config, seeds: int = REPRODUCE_SEEDS, quick: bool = False) -> Plan:
    import itertools
    readings = QUICK_READINGS if quick else READINGS
    mus = list(map(float, QUICK_SWEEP if quick else SWEEP))
    seed_list = [base["sim.seed"] + i for i in range(1 if quick else max(1, seeds))]
    keys = [k for k, _ in PRODUCT]
    combos = [] if quick else [dict(zip(keys, c)) for c in itertools.product(*(v for _, v in PRODUCT))]
    sections = [(ov, base.replace(**ov), step_base.replace(**ov)) for ov in [ov for _, ov in readings] + combos]
    runs = [r for _, cfg, step in sections for r in requests(cfg, step, seed_list, mus)]
    if not quick:
        runs += [(c, "plain") for c in fmu_check_configs(base)]
    return Plan(readings, mus, seed_list, sections, runs, fmu_check=not quick)


def build_report(base: Config, step_base: Config, seeds: int = REPRODUCE_SEEDS, quick: bool = False,
                 quiet: bool = False, command: str = "cosim reproduce", engine=None) -> Report:
    """The report of every claim under every reading.  Its closed-loop runs are planned first and run on
    ``engine`` when one is given (``RunCache.fill``; the command makes it), else one at a time here as the
    claims ask for them: the same report either way."""
    from concurrent.futures import ThreadPoolExecutor

    from ..stability.l2 import L2LoopMap
    t0 = time.perf_counter()
    p = plan_report(base, step_base, seeds, quick)
    cells, configs, extra = {}, {}, {}
    # The readings' L2 loop maps need no run: made in a thread of this process while the engine's workers run
    # (this process only waits on them then), not after the runs on one core.  Without an engine, as they come.
    ahead = ThreadPoolExecutor(1) if engine is not None else None
    maps = [ahead.submit(L2LoopMap, cfg) if ahead else None for _, cfg, _ in p.sections]
    try:
        with planned_runs(p.requests, "reproduce", quiet, engine) as cache:
            for (name, _), (_, cfg, step), m in zip(p.readings, p.sections, maps):
                configs[name] = cfg
                cells[name] = evaluate(cache, cfg, step, p.seeds, p.mus, m and m.result())
            if p.fmu_check:
                extra["fmu"] = _fmu_cross_check(cache, base)
            product = [(ov, evaluate(cache, cfg, step, p.seeds, p.mus, m and m.result()))
                       for (ov, cfg, step), m in zip(p.sections[len(p.readings):], maps[len(p.readings):])]
    finally:
        if ahead is not None:
            ahead.shutdown(cancel_futures=True)
    return Report([n for n, _ in p.readings], cells, configs, p.seeds, p.mus, cache.runs,
                  time.perf_counter() - t0, command, extra, product, {n: dict(ov) for n, ov in p.readings})


def fmu_check_configs(base: Config) -> tuple[Config, Config]:
    """The preset's ℓ1 loop as configured (the exact ideal loop), and on the FMU plant with the channel on."""
    return l1_loop(base), l1_loop(base).replace(**{"plant.model": "fmu", "channel.enabled": True})


def _fmu_cross_check(cache: RunCache, base: Config) -> dict[str, Any]:
    """The preset once on the FMU plant with the MAVLink channel on, against the exact ideal loop."""
    exact_cfg, fmu_cfg = fmu_check_configs(base)
    exact = cache.get(exact_cfg)
    try:
        fmu = cache.get(fmu_cfg)
    except Exception as err:  # a missing compiler or fmpy problem must not sink the report
        return {"error": f"{type(err).__name__}: {err}"}
    conv = base["metrics.nonzero_count"]
    return {"exact_rms": exact.rms, "fmu_rms": fmu.rms, "fmu_verdict": fmu.verdict,
            "exact_nz50": int(exact.nonzeros(conv)[K_COEF]), "fmu_nz50": int(fmu.nonzeros(conv)[K_COEF])
            if fmu.periods > K_COEF else None}
