"""The empirical stability map of the ℓ1 loop beside its certificate and the L2 boundary (issue 16).

The sweeps ``docs/stability/{paper,unstable,resonant,slow}.toml`` run the ℓ1 loop on the exact path with
θ̂ = θ (the certificate's assumptions) over μ × K × iterations × start, 20 seeds each, 300 periods from
x(0) = (0.1, 0).  From their rows this module

* aggregates each configuration over its seeds (``summarise``): how many runs diverged (crossed
  ``sim.divergence_bound``), the median and largest growth factor per period of ‖x[k]‖
  (``cosim.sweep.point.state_growth``), the median RMS and largest ‖x[k]‖;
* adds the certificate of ``cosim.studies.stability.l1``, computed on an engine (``certificates``, one
  task per plant, K and seed): ρ(M) for the worst sample set and whether it certifies (ρ(M) < 1 with its
  bound on ‖x[k]‖ below the divergence bound: the same for every seed and μ), and for the cold start how
  many seeds are bounded along their own draws (the envelope's rate < 1 and E_k below the divergence
  bound), how many runs went above their envelope (never, or the bound is wrong), and how many seeds the
  certificate calls unstable (the run stays in the dead zone until it crosses the divergence bound);
* computes the exact L2 boundary on the same plants (``cosim.studies.stability.l2``: where ρ(F(μ₂)) crosses 1);
* and ``cosim.studies.stability.report.write_all`` writes ``docs/stability/summary.csv``, the report
  ``docs/stability.md`` rendered from that summary as written (so its numbers are the CSV's) and the figures.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .. import summary_csv

#: the configuration keys of a map (the sweep's axes besides the seed)
KEYS = ("control.mu", "control.samples", "control.iterations", "control.start")
SUMMARY_COLUMNS = ["plant", *KEYS, "periods", "x0", "seeds", "diverged", "growth_median", "growth_max", "rms_median",
                   "max_state_median", "certified", "rho_worst", "bounded_seeds", "envelope_rate_median",
                   "envelope_max_median", "above_envelope", "unstable_seeds"]
_TEXT = ("plant", "control.start", "certified", "x0")
_INT = ("control.samples", "control.iterations", "periods", "seeds", "diverged", "bounded_seeds", "above_envelope",
        "unstable_seeds")
# -- the certificate of every (plant, K, seed), in workers -----------------------------------------
def seed_certificate(task: dict[str, Any]) -> dict[str, Any]:
    """Everything the map needs from the certificate for one (plant, K, seed): a module-level function, so
    an engine's workers can run it.  ``task``: the configuration's values, the horizon, the iteration
    counts, the starts and the μ values of the sweep."""
    from ...config import resolve
    from .l1 import L1LoopBound
    bound = L1LoopBound(resolve(None, overrides=task["values"]))
    periods = task["periods"]
    out: dict[str, Any] = {"worst": {}, "envelope": {}, "crossing": {}}
    for T in task["iterations"]:
        for start in task["starts"]:
            cert = bound.certify(iterations=T, start=start)
            out["worst"][(T, start)] = (cert.rho_worst, cert.verdict == "certified")
        if "cold" in task["starts"]:
            for mu in task["mus"]:
                env = bound.envelope(periods, T, mu)
                out["envelope"].setdefault(T, {})[mu] = (env.rate, float(env.bound.max()), env.bounded)
    for mu in task["mus"]:           # the dead zone's prediction; ``certify`` says unstable when ρ(M) ≥ 1 too
        out["crossing"][mu] = bound.open_loop_crossing(bound.dead_zone_radius(mu, bound.r_max), periods) is not None
    return out


def certificates(plant_rows: dict[str, tuple[Sequence[dict], Callable]], engine=None,
                 progress: Callable[[int, int], None] | None = None) -> dict[tuple, dict[str, Any]]:
    """(plant, K, seed) → ``seed_certificate``'s result, on ``engine`` (or here, one after the other)."""
    tasks, keys = [], []
    for plant, (rows, config_of) in plant_rows.items():
        first: dict[tuple, dict] = {}
        for r in rows:
            first.setdefault((int(r["control.samples"]), int(r["sim.seed"])), r)
        iters = sorted({int(r["control.iterations"]) for r in rows})
        starts = sorted({r["control.start"] for r in rows})
        mus = sorted({float(r["control.mu"]) for r in rows})
        periods = max(int(config_of(r)["sim.periods"]) for r in first.values())
        for (K, seed), r in sorted(first.items()):
            keys.append((plant, K, seed))
            tasks.append({"values": dict(config_of(r).values), "periods": periods, "iterations": iters,
                          "starts": starts, "mus": mus})
    results: dict[tuple, dict] = {}
    if engine is None:
        for i, (key, task) in enumerate(zip(keys, tasks)):
            results[key] = seed_certificate(task)
            if progress:
                progress(i + 1, len(tasks))
    else:
        for done, (i, value) in enumerate(engine.map(seed_certificate, tasks), start=1):
            results[keys[i]] = value
            if progress:
                progress(done, len(tasks))
    return results


# -- the per-configuration summary -----------------------------------------------------------------
def summarise(plant: str, rows: Sequence[dict[str, Any]], certs: dict[tuple, dict[str, Any]],
              config_of: Callable[[dict[str, Any]], Any]) -> list[dict]:
    """One row per configuration of ``plant``'s sweep (the ``KEYS``), its seeds aggregated."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (float(r["control.mu"]), int(r["control.samples"]), int(r["control.iterations"]), r["control.start"])
        groups.setdefault(key, []).append(r)
    out = []
    for (mu, K, T, start), runs in sorted(groups.items()):
        growth = [g for g in (r["state_growth"] for r in runs) if g is not None and math.isfinite(g)]
        seed_certs = [certs[(plant, K, int(r["sim.seed"]))] for r in runs]
        rho, certified = seed_certs[0]["worst"][(T, start)]
        row = {"plant": plant, "control.mu": mu, "control.samples": K, "control.iterations": T,
               "control.start": start, "periods": int(config_of(runs[0])["sim.periods"]),
               "x0": str(tuple(config_of(runs[0])["plant.x0"])), "seeds": len(runs),
               "diverged": sum(r["verdict"] == "unstable" for r in runs),
               "growth_median": _median(growth), "growth_max": max(growth) if growth else None,
               "rms_median": _median([r["rms"] for r in runs if r["rms"] is not None]),
               "max_state_median": _median([r["max_state_norm"] for r in runs if r["max_state_norm"] is not None]),
               "certified": "yes" if certified else "no", "rho_worst": rho,
               "bounded_seeds": None, "envelope_rate_median": None, "envelope_max_median": None,
               "above_envelope": None,
               "unstable_seeds": sum(c["crossing"][mu] and rho >= 1.0 for c in seed_certs)
               if start == "cold" else None}
        if start == "cold":
            env = [c["envelope"][T][mu] for c in seed_certs]
            row["bounded_seeds"] = sum(bounded for _, _, bounded in env)
            row["envelope_rate_median"] = _median([rate for rate, _, _ in env])
            row["envelope_max_median"] = _median([e for _, e, _ in env])
            row["above_envelope"] = sum(r["max_state_norm"] is not None and r["max_state_norm"] > e * (1 + 1e-9)
                                        for r, (_, e, _) in zip(runs, env))
        out.append(row)
    return out


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def write_summary(configs: Sequence[dict[str, Any]], path: Path) -> Path:
    return summary_csv.write(configs, SUMMARY_COLUMNS, path, digits=6)


def read_summary(path: Path) -> list[dict[str, Any]]:
    """``summary.csv`` back into the rows ``summarise`` made (the rounding of ``write_summary`` included)."""
    return summary_csv.read(path, SUMMARY_COLUMNS, _TEXT, _INT)


# -- the L2 boundary on the same plants ------------------------------------------------------------
#: the μ₂ range of the L2 boundary: the unstable preset's L2 loop is stable only up to μ₂ ≈ 530
L2_RANGE = (1e-8, 1e4)
L2_MUS = np.logspace(-7, 4, 221)


def l2_boundaries(configs: dict[str, Any], mus: np.ndarray) -> dict[str, dict[str, Any]]:
    """plant → {"crossings": μ₂ in ``L2_RANGE`` where ρ(F) crosses 1, "rho": ρ(F(μ₂)) on ``mus``, "stable_low":
    whether the loop is stable at the range's low end}."""
    from .l2 import L2LoopMap, critical_mu2, radius_curve
    out = {}
    for plant, cfg in configs.items():
        loop = L2LoopMap(cfg)
        out[plant] = {"crossings": critical_mu2(loop, *L2_RANGE), "rho": radius_curve(loop, mus),
                      "stable_low": loop.spectral_radius(L2_RANGE[0]) < 1.0}
    return out
