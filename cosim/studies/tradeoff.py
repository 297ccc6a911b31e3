"""How few bits per period the loop can live with: the trade-off study of issue 15 from sweep tables.

The sweeps ``docs/tradeoff/l1.toml`` (ℓ1 over μ × value coding × index coding × ``channel.budget_bits``)
and ``docs/tradeoff/baselines.toml`` (L2, dense and truncated, under each value coding) run the paper's
loop on the exact path with the channel on, 5 seeds each.  This module

* aggregates each configuration over its seeds (``summarise``): mean RMS with its min–max, mean θ
  payload bits per period, mean bit rate on the wire (MAVLink frames plus IP/UDP headers);
* finds the Pareto front of mean RMS against mean payload bits and against the wire bit rate
  (``pareto``: a configuration is on it when no other has both fewer bits and a lower RMS);
* states the findings (``findings``): the best configuration at each payload budget, how far it beats
  the best baseline that fits the same budget, and from which quantiser width down the quantisation
  error, not the sparsity, sets the RMS;
* writes ``docs/tradeoff.md``, ``docs/tradeoff/summary.csv`` and two PNG figures (``write_all``).

Only configurations whose seeds all completed (verdict ok or poor) enter the front; the others are counted.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import summary_csv
from .runs import COMPLETED

#: the configuration keys of the study (the sweep tables' axis columns)
KEYS = ("control.method", "control.mu", "control.mu2", "channel.index_coding", "channel.budget_bits",
        "channel.value_coding", "channel.value_bits")
#: payload budgets (bits per period) at which the findings name the best configuration
BUDGETS = (24, 32, 48, 64, 96, 128, 192, 512, 4096)
#: the quantiser is "dominating" once the RMS is this much above the same loop's with float32 values
QUANT_EXCESS = 0.05
SUMMARY_COLUMNS = ["family", *KEYS, "seeds", "completed", "rms", "rms_min", "rms_max", "payload_bits",
                   "wire_bits", "bit_rate_bps"]


def family(row: dict[str, Any]) -> str:
    """ℓ1 | ℓ1 float32 (the paper's packets: unbudgeted float32) | L2 dense | L2 truncated."""
    method = row["control.method"]
    if method == "l1":
        unbudgeted = row["channel.budget_bits"] is None
        return "ℓ1 float32" if unbudgeted and row["channel.value_coding"] == "float32" else "ℓ1"
    return "L2 dense" if method == "l2" else "L2 truncated"


def _norm(key: str, v: Any) -> Any:
    """One spelling per value: missing and NaN (no budget, a law without μ) are None."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if key == "channel.budget_bits" or key == "channel.value_bits":
        return int(v)
    return float(v) if isinstance(v, (int, float, np.number)) and key.startswith("control.mu") else v


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per configuration (the ``KEYS``), its seeds aggregated; value_bits kept only for uniform."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        cfg = {k: _norm(k, r.get(k)) for k in KEYS}
        if cfg["channel.value_coding"] != "uniform":
            cfg["channel.value_bits"] = None
        groups.setdefault(tuple(cfg.items()), []).append(r)
    out = []
    for key, runs in groups.items():
        cfg = dict(key)
        done = [r for r in runs if r["verdict"] in COMPLETED]
        rms = np.array([r["rms"] for r in done], dtype=float)
        mean = (lambda col: float(np.mean([r[col] for r in done])) if done else math.nan)
        out.append({"family": family(cfg), **cfg, "seeds": len(runs), "completed": len(done),
                    "rms": float(rms.mean()) if done else math.nan,
                    "rms_min": float(rms.min()) if done else math.nan,
                    "rms_max": float(rms.max()) if done else math.nan,
                    "payload_bits": mean("mean_payload_bits"), "wire_bits": mean("mean_wire_bits"),
                    "bit_rate_bps": mean("bit_rate_bps")})
    out.sort(key=lambda s: (s["payload_bits"], s["rms"]))
    return out


def pareto(configs: Sequence[dict[str, Any]], cost: str = "payload_bits") -> list[dict[str, Any]]:
    """The configurations no other beats in both ``cost`` and mean RMS (all seeds completed), by cost."""
    ok = sorted((c for c in configs if c["completed"] == c["seeds"] and math.isfinite(c["rms"])),
                key=lambda c: (c[cost], c["rms"]))
    front, best = [], math.inf
    for c in ok:
        if c["rms"] < best:
            front.append(c)
            best = c["rms"]
    return front


def best_within(configs: Sequence[dict[str, Any]], budget: float, families: Sequence[str],
                cost: str = "payload_bits") -> dict[str, Any] | None:
    """The lowest mean RMS among ``families`` whose mean ``cost`` is at most ``budget``."""
    fit = [c for c in configs if c["family"] in families and c["completed"] == c["seeds"]
           and c[cost] <= budget and math.isfinite(c["rms"])]
    return min(fit, key=lambda c: (c["rms"], c[cost])) if fit else None


def quantisation_knee(configs: Sequence[dict[str, Any]], mu: float) -> tuple[int | None, float, list]:
    """For the unbudgeted ℓ1 loop at ``mu`` (auto index coding): the smallest uniform width b whose RMS is
    within ``QUANT_EXCESS`` of the float32 loop's and stays so for every wider b, the float32 RMS, and
    (b, RMS) for every b."""
    base = [c for c in configs if c["control.method"] == "l1" and c["control.mu"] == mu
            and c["channel.budget_bits"] is None and c["channel.index_coding"] == "auto"]
    f32 = next((c["rms"] for c in base if c["channel.value_coding"] == "float32"), math.nan)
    widths = sorted((c["channel.value_bits"], c["rms"]) for c in base if c["channel.value_coding"] == "uniform")
    knee = None
    for b, rms in reversed(widths):
        if not rms <= f32 * (1 + QUANT_EXCESS):
            break
        knee = b
    return knee, f32, widths


def _g(v: float | None) -> str:
    """A number, or the base configuration's value for a key that was no axis of the sweep."""
    return "the base's" if v is None else f"{v:g}"


def describe(c: dict[str, Any]) -> str:
    """A configuration in words (its law, μ, value and index coding, budget)."""
    law = (f"ℓ1, μ = {_g(c['control.mu'])}" if c["control.method"] == "l1" else
           f"{'L2' if c['control.method'] == 'l2' else 'truncated L2'}, μ₂ = {_g(c['control.mu2'])}")
    values = (f"uniform b = {c['channel.value_bits']}" if c["channel.value_coding"] == "uniform"
              else c["channel.value_coding"])
    budget = "no budget" if c["channel.budget_bits"] is None else f"budget {c['channel.budget_bits']} bits"
    nothing = " (nothing fits the budget: θ̂ = 0)" if c.get("payload_bits") == 0 else ""
    index = f", {c['channel.index_coding']} index" if c["channel.index_coding"] else ""
    return f"{law}, {values}{index}, {budget}{nothing}"


def headline(f: dict[str, Any]) -> list[str]:
    """The findings in sentences, every number from ``findings``."""
    front = [c for c in f["front"] if c["payload_bits"] > 0]
    best = min(front, key=lambda c: c["rms"])
    near = next(c for c in front if c["rms"] <= best["rms"] * 1.15)
    paper = best_within(f["all"], math.inf, ("ℓ1 float32",))
    dense = best_within(f["all"], math.inf, ("L2 dense",))
    trunc = best_within(f["all"], math.inf, ("L2 truncated",))
    ratios = [r["baseline"]["rms"] / r["ours"]["rms"] for r in f["budgets"] if r["ours"] and r["baseline"]]
    empty = min(c["bit_rate_bps"] for c in f["all"] if c["payload_bits"] == 0) if any(
        c["payload_bits"] == 0 for c in f["all"]) else None
    knees = {mu: k for mu, (k, _, _) in f["knees"].items()}
    if not front:
        return ["- Nothing on the front sends bits: no finding."]
    out = [f"- **Best tracking:** {describe(best)}: RMS {_pm(best)} at {best['payload_bits']:.1f} payload bits per "
           f"period. Within 15 % of that, {near['payload_bits']:.1f} bits suffice ({describe(near)}, RMS {_pm(near)}).",
           "- **Quantisation:** the knee (table below) is at b = "
           + ", ".join(f"{k} for μ = {_g(mu)}" for mu, k in knees.items())
           + ": below it the quantiser's error, not the sparsity, sets the RMS."]
    if paper and paper["rms"] > best["rms"]:
        cheapest = min((c for c in front if c["rms"] < paper["rms"]), key=lambda c: c["payload_bits"])
        share = lambda c: f"{c['payload_bits'] / paper['payload_bits']:.1%}"     # noqa: E731
        out.insert(1, f"- **Against the paper's packets** (ℓ1 with float32 values, no budget): their best is "
                      f"{describe(paper)}, RMS {_pm(paper)} at {paper['payload_bits']:.1f} bits. The front beats it "
                      f"from {cheapest['payload_bits']:.1f} bits on, {share(cheapest)} of those bits "
                      f"({describe(cheapest)}, RMS {_pm(cheapest)}); its best tracking takes {share(best)} "
                      f"({best['payload_bits']:.1f} bits, RMS {_pm(best)}).")
    if ratios and trunc and dense:
        out.insert(2, f"- **Against the baselines:** at every budget where a baseline fits, the best ℓ1 configuration's "
                      f"RMS is {min(ratios):.2f}–{max(ratios):.2f}× lower. The best truncated L2 is {describe(trunc)} "
                      f"(RMS {_pm(trunc)} at {trunc['payload_bits']:.1f} bits); dense L2 needs "
                      f"{dense['payload_bits']:.0f} bits for its best, RMS {_pm(dense)}.")
    if empty is not None:
        out.append(f"- **On the wire** the headers dominate: a frame that carries nothing costs {empty:.1f} bit/s "
                   f"(MAVLink framing plus 28 bytes of IP/UDP per period), and the whole front lies between "
                   f"{min(c['bit_rate_bps'] for c in front):.1f} and {max(c['bit_rate_bps'] for c in front):.1f} bit/s; "
                   "fewer payload bits buy little there unless the headers shrink.")
    return out


def _seeds(configs: Sequence[dict[str, Any]]) -> str:
    """The seeds per configuration: one number, or the range when they differ."""
    n = sorted({c["seeds"] for c in configs})
    return str(n[0]) if len(n) == 1 else f"{n[0]}–{n[-1]}"


def _pm(c: dict[str, Any]) -> str:
    return f"{c['rms']:.4f} ({c['rms_min']:.4f}–{c['rms_max']:.4f})"


def findings(configs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Everything ``docs/tradeoff.md`` states, computed from the per-configuration summary."""
    baselines = ("L2 dense", "L2 truncated", "ℓ1 float32")
    rows = []
    for B in BUDGETS:
        ours = best_within(configs, B, ("ℓ1", "ℓ1 float32"))
        base = best_within(configs, B, baselines)
        rows.append({"budget": B, "ours": ours, "baseline": base})
    mus = sorted({c["control.mu"] for c in configs if c["control.method"] == "l1"},
                 key=lambda m: (m is None, m or 0.0))
    knees = {mu: quantisation_knee(configs, mu) for mu in mus}
    counts = {f: sum(c["seeds"] for c in configs if c["family"] == f) for f in ("ℓ1", "ℓ1 float32", "L2 dense",
                                                                              "L2 truncated")}
    incomplete = [c for c in configs if c["completed"] < c["seeds"]]
    return {"budgets": rows, "knees": knees, "runs": counts, "configs": len(configs), "all": list(configs),
            "incomplete": len(incomplete), "front": pareto(configs), "front_rate": pareto(configs, "bit_rate_bps")}


def render(configs: Sequence[dict[str, Any]], command: str) -> str:
    """docs/tradeoff.md from the per-configuration summary (``summarise``)."""
    f = findings(configs)
    n_runs = sum(f["runs"].values())
    lines = ["# Bits against control: the trade-off study", "",
             f"Generated by `{command}` from the sweeps `docs/tradeoff/l1.toml` and `docs/tradeoff/baselines.toml`: "
             f"{n_runs} runs of the paper's loop (exact path, channel on over an ideal link, 101 periods), "
             f"{f['configs']} configurations × {_seeds(configs)} seeds ({', '.join(f'{k}: {v}' for k, v in f['runs'].items())} runs). "
             "RMS is the mean over the seeds, with their min–max; bits are the mean θ payload per period "
             "(the codec's bits, before framing); the wire rate adds the MAVLink frame and 28 bytes of IP/UDP "
             f"per datagram. Configurations with a seed that did not complete: {f['incomplete']}. "
             "The per-configuration table is `docs/tradeoff/summary.csv`.", "",
             "## Findings", "", *headline(f), "",
             "![RMS against payload bits](figures/tradeoff_bits.png)", "",
             "## The best configuration at each payload budget", "",
             "| budget (bits/period) | best ℓ1 configuration | its bits | its RMS (seed range) | best baseline that fits "
             "| its bits | its RMS | baseline RMS / ℓ1 RMS |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in f["budgets"]:
        o, b = r["ours"], r["baseline"]
        ours = (f"{describe(o)} | {o['payload_bits']:.1f} | {_pm(o)}" if o else "nothing completes | – | –")
        base = (f"{b['family']}: {describe(b)} | {b['payload_bits']:.1f} | {_pm(b)} | "
                + (f"{b['rms'] / o['rms']:.2f}" if o else "–")) if b else "none fits | – | – | –"
        lines.append(f"| {r['budget']} | {ours} | {base} |")
    lines += ["", "## The Pareto fronts", "",
              "RMS against the mean payload bits per period (every configuration that no other beats in both):", "",
              "| bits/period | wire bit/s | RMS (seed range) | configuration |", "| --- | --- | --- | --- |"]
    lines += [f"| {c['payload_bits']:.1f} | {c['bit_rate_bps']:.1f} | {_pm(c)} | {c['family']}: {describe(c)} |"
              for c in f["front"]]
    lines += ["", "RMS against the bit rate on the wire, headers included "
              "(![RMS against the wire rate](figures/tradeoff_rate.png)):", "",
              "| wire bit/s | bits/period | RMS (seed range) | configuration |", "| --- | --- | --- | --- |"]
    lines += [f"| {c['bit_rate_bps']:.1f} | {c['payload_bits']:.1f} | {_pm(c)} | {c['family']}: {describe(c)} |"
              for c in f["front_rate"]]
    lines += ["", "## Where quantisation starts to dominate", "",
              f"The unbudgeted ℓ1 loop (auto index coding) with uniform values of b bits against the same loop "
              f"with float32 values; the knee is the smallest b from which every wider quantiser stays within "
              f"{100 * QUANT_EXCESS:g} % of the float32 RMS. Below it the quantisation error, not the sparsity, "
              "sets the tracking error.", "",
              "| μ | float32 RMS | knee b | RMS at b = " + " | ".join(str(b) for b, _ in
                                                                    next(iter(f["knees"].values()))[2]) + " |",
              "| --- | --- | --- | " + " | ".join("---" for _ in next(iter(f["knees"].values()))[2]) + " |"]
    for mu, (knee, f32, widths) in f["knees"].items():
        lines.append(f"| {_g(mu)} | {f32:.4f} | {knee if knee is not None else 'none'} | "
                     + " | ".join(f"{rms:.4f}" for _, rms in widths) + " |")
    lines += ["", "## Spot check on the FMU path", "", "<!-- fmu-check -->", ""]
    return "\n".join(lines)


def overrides(c: dict[str, Any], seed: int) -> dict[str, Any]:
    """The configuration keys of a summary row, for ``cosim.config.resolve`` (no budget: "none")."""
    o = {k: ("none" if k == "channel.budget_bits" else None) if c[k] is None else c[k] for k in KEYS}
    return {k: v for k, v in o.items() if v is not None} | {"sim.seed": seed}


def fmu_check(front: Sequence[dict[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The front's configurations (those that send bits) on the FMU path: mean RMS over ``seeds`` next to
    the exact path's (one BLAS thread, as the sweep's workers: ``cosim.blas``)."""
    from ..blas import single_threaded
    from ..config import resolve
    from ..loop import run
    single_threaded()
    out = []
    for c in front:
        if c["payload_bits"] <= 0:
            continue
        rms = [run(resolve("paper", overrides={**overrides(c, s), "plant.model": "fmu", "sim.open_loop": False}),
                   keep="scalars").rms for s in seeds]
        out.append({"config": c, "fmu_rms": float(np.mean(rms)), "fmu_min": float(np.min(rms)),
                    "fmu_max": float(np.max(rms))})
    return out


def render_fmu_check(checks: Sequence[dict[str, Any]], seeds: Sequence[int]) -> str:
    lines = ["The configurations of the payload front that send bits, run again on the FMU path (the built-in "
             f"plant FMU, Co-Simulation) with the same seeds ({', '.join(map(str, seeds))}):", "",
             "| configuration | bits/period | RMS exact path | RMS FMU path | relative difference |",
             "| --- | --- | --- | --- | --- |"]
    for ch in checks:
        c = ch["config"]
        lines.append(f"| {c['family']}: {describe(c)} | {c['payload_bits']:.1f} | {_pm(c)} | {ch['fmu_rms']:.4f} "
                     f"({ch['fmu_min']:.4f}–{ch['fmu_max']:.4f}) | {abs(ch['fmu_rms'] - c['rms']) / c['rms']:.1e} |")
    return "\n".join(lines)


def write_all(dirs: Sequence[Path], docs: Path, command: str, fmu: bool = True) -> dict[str, Path]:
    """docs/tradeoff.md, docs/tradeoff/summary.csv, docs/figures/tradeoff_{bits,rate}.png from the sweep tables
    in ``dirs`` (and the FMU spot check)."""
    rows = read_tables(dirs)
    seeds = sorted({int(r["sim.seed"]) for r in rows if r.get("sim.seed") is not None}) or [0]
    configs = summarise(rows)
    paths = {"summary": write_summary(configs, docs / "tradeoff" / "summary.csv")}
    configs = read_summary(paths["summary"])            # the report says what the committed table says
    paths["bits"] = plot(configs, "payload_bits", docs / "figures" / "tradeoff_bits.png")
    paths["rate"] = plot(configs, "bit_rate_bps", docs / "figures" / "tradeoff_rate.png")
    text = render(configs, command)
    check = render_fmu_check(fmu_check(pareto(configs), seeds), seeds) if fmu else "(not run: --no-fmu)"
    paths["report"] = docs / "tradeoff.md"
    paths["report"].write_text(text.replace("<!-- fmu-check -->", check))
    return paths


def read_tables(dirs: Sequence[Path]) -> list[dict[str, Any]]:
    """Every row of the sweeps' ``results.parquet`` in ``dirs`` (pandas, as the README shows)."""
    import pandas as pd
    frames = []
    for d in dirs:
        path = Path(d) / "results.parquet"
        if not path.is_file():
            raise FileNotFoundError(f"no sweep table at {path}: run `cosim sweep SPEC --out {d}` first")
        frames.append(pd.read_parquet(path))
    table = pd.concat(frames, ignore_index=True)
    for k in KEYS:
        if k not in table:
            table[k] = None
    return table.astype(object).where(table.notna(), None).to_dict("records")


def write_summary(configs: Sequence[dict[str, Any]], path: Path) -> Path:
    return summary_csv.write(configs, SUMMARY_COLUMNS, path, digits=10)


def read_summary(path: Path) -> list[dict[str, Any]]:
    """``summary.csv`` back into the rows ``summarise`` made (the rounding of ``write_summary`` included)."""
    return summary_csv.read(path, SUMMARY_COLUMNS,
                            text=("family", "control.method", "channel.index_coding", "channel.value_coding"),
                            integers=("channel.budget_bits", "channel.value_bits", "seeds", "completed"))


def plot(configs: Sequence[dict[str, Any]], cost: str, path: Path) -> Path:
    """Mean RMS against ``cost`` for every configuration, by family, with the front and its seed ranges."""
    from .figures import _plt
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 5))
    styles = {"ℓ1": ("0.7", "o", 10), "ℓ1 float32": ("tab:blue", "s", 30), "L2 dense": ("tab:red", "^", 30),
              "L2 truncated": ("tab:orange", "v", 30)}
    for fam, (color, marker, size) in styles.items():
        pts = [c for c in configs if c["family"] == fam and c["completed"] == c["seeds"] and c[cost] > 0]
        if pts:
            ax.scatter([c[cost] for c in pts], [c["rms"] for c in pts], s=size, c=color, marker=marker, label=fam)
    front = [c for c in pareto(configs, cost) if c[cost] > 0]
    x = np.array([c[cost] for c in front])
    y = np.array([c["rms"] for c in front])
    err = np.array([[c["rms"] - c["rms_min"] for c in front], [c["rms_max"] - c["rms"] for c in front]])
    ax.errorbar(x, y, yerr=err, color="k", drawstyle="steps-post", marker=".", capsize=2, label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("mean θ payload bits per period" if cost == "payload_bits" else
                  "mean bit rate on the wire [bit/s] (MAVLink + IP/UDP)")
    ax.set_ylabel(f"RMS tracking error (mean over {_seeds(configs)} seeds; bars: min–max)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
