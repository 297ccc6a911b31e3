"""The stability map's report: its findings, tables and figures (``docs/stability.md``), rendered from the
per-configuration summary of ``cosim.studies.stability.map`` as written to its CSV, and the L2 boundaries.

``render`` says, for each plant, how many runs diverged and where (by start, iterations and K), what the
certificate covers (``cosim.studies.stability.l1``: the worst-case small-gain condition, the envelope along
the draws, the dead zone), how conservative it is (``momentum_gain``: the momentum bound against sampled
pairs; how far above the runs the envelope is; which never-diverging configurations it misses and why), how
K trades against μ, and where the L2 loop is stable; ``plot_map`` and ``plot_l2`` draw the map and ρ(F(μ₂));
``write_all`` computes the map and writes all of it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .map import KEYS, L2_MUS, L2_RANGE, certificates, l2_boundaries, read_summary, summarise, write_summary

PLANTS = {"paper": "the paper's plant (poles −5, −10)",
          "unstable": "open-loop unstable (poles +0.1, −5)",
          "resonant": "lightly damped resonance (ω = 7 rad/s, ζ = 0.005)",
          "slow": "slow, well damped (poles −1, −2, y = x₁)"}



def l2_sentence(b: dict[str, Any]) -> str:
    """Where the L2 loop is stable within ``L2_RANGE``, from its crossings (stability alternates at each)."""
    ends = [L2_RANGE[0], *b["crossings"], L2_RANGE[1]]
    stable = [(a, z) for i, (a, z) in enumerate(zip(ends[:-1], ends[1:])) if b["stable_low"] == (i % 2 == 0)]
    lo, hi = (f"{v:.3g}" for v in L2_RANGE)
    if not stable:
        return f"unstable for every μ₂ in [{lo}, {hi}]"
    return "stable for μ₂ in " + " and ".join(
        f"{'[' if a == L2_RANGE[0] else '('}{a:.3g}, {z:.3g}{']' if z == L2_RANGE[1] else ')'}" for a, z in stable) + \
        (f" (scanned: [{lo}, {hi}])" if b["crossings"] else "")



def plant_findings(configs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The counts the report states for one plant."""
    cold = [c for c in configs if c["control.start"] == "cold"]
    never = [c for c in configs if c["diverged"] == 0]
    return {
        "configs": len(configs), "runs": sum(c["seeds"] for c in configs),
        "diverged_runs": sum(c["diverged"] for c in configs),
        "any_diverged": sum(c["diverged"] > 0 for c in configs),
        "all_diverged": sum(c["diverged"] == c["seeds"] for c in configs),
        "never": len(never),
        "certified": sum(c["certified"] == "yes" for c in configs),
        "cold": len(cold), "cold_never": sum(c["diverged"] == 0 for c in cold),
        "bounded_all": sum(c["bounded_seeds"] == c["seeds"] for c in cold),
        "bounded_all_never": sum(c["bounded_seeds"] == c["seeds"] and c["diverged"] == 0 for c in cold),
        "bounded_seed_runs": sum(c["bounded_seeds"] for c in cold),
        "above_envelope": sum(c["above_envelope"] for c in cold),
        "unstable_verdicts": sum(c["unstable_seeds"] for c in cold),
        "unstable_verdict_configs_all_diverged": sum(c["unstable_seeds"] > 0 and c["diverged"] == c["seeds"]
                                                     for c in cold),
        "unstable_verdict_configs": sum(c["unstable_seeds"] > 0 for c in cold),
        "rho_worst_min": min(c["rho_worst"] for c in configs),
        "tightness": tightness(cold),
        "misses": [c for c in cold if c["diverged"] == 0 and c["bounded_seeds"] != c["seeds"]],
        "diverging": diverging(configs),
        "mu_invariant": len({frozenset(diverging([c for c in configs if c["control.mu"] == mu]).items())
                             for mu in {c["control.mu"] for c in configs}}) == 1,
        "cold_diverged_runs": sum(c["diverged"] for c in cold),
        "warm_diverged_runs": sum(c["diverged"] for c in configs if c["control.start"] == "warm"),
        "amplitude": amplitude(configs),
    }


def tightness(cold: Sequence[dict[str, Any]]) -> tuple[float, float, int] | None:
    """(μ, median of E_max / the runs' largest ‖x[k]‖, configurations) over the cold configurations bounded on
    every draw at the smallest μ of the sweep: how far above the runs the envelope is."""
    if not cold:
        return None
    mu = min(c["control.mu"] for c in cold)
    ratios = [c["envelope_max_median"] / c["max_state_median"] for c in cold
              if c["control.mu"] == mu and c["bounded_seeds"] == c["seeds"] and c["max_state_median"]]
    return (mu, float(np.median(ratios)), len(ratios)) if ratios else None


def diverging(configs: Sequence[dict[str, Any]]) -> dict[tuple, tuple]:
    """(start, T) → the K values where some run diverged (at any μ), for the (start, T) that have any."""
    out: dict[tuple, set] = {}
    for c in configs:
        if c["diverged"]:
            out.setdefault((c["control.start"], c["control.iterations"]), set()).add(c["control.samples"])
    return {k: tuple(sorted(v)) for k, v in sorted(out.items(), key=lambda kv: (kv[0][0], kv[0][1]))}


def amplitude(configs: Sequence[dict[str, Any]]) -> list[tuple[float, float]]:
    """(μ, median over the configurations that never diverged of their median max ‖x[k]‖), by μ."""
    out = []
    for mu in sorted({c["control.mu"] for c in configs}):
        v = [c["max_state_median"] for c in configs if c["control.mu"] == mu and c["diverged"] == 0
             and c["max_state_median"] is not None]
        if v:
            out.append((mu, float(np.median(v))))
    return out


def _diverging_text(d: dict[tuple, tuple]) -> str:
    if not d:
        return "no run diverged anywhere in the map"
    return "runs diverge only at " + "; ".join(f"{start} start, T = {T}, K ∈ {{{', '.join(map(str, Ks))}}}"
                                               for (start, T), Ks in d.items())


def _g(v: float | None) -> str:
    return "–" if v is None else f"{v:g}"


def _table(configs: Sequence[dict], rows_key: str, cols_key: str, value: Callable[[list[dict]], str],
           row_label: Callable[[Any], str] = str) -> list[str]:
    rows = sorted({c[rows_key] for c in configs}, key=_order)
    cols = sorted({c[cols_key] for c in configs}, key=_order)
    lines = [f"| {rows_key} \\ {cols_key} | " + " | ".join(_g(c) if isinstance(c, float) else str(c) for c in cols)
             + " |", "| --- | " + " | ".join("---" for _ in cols) + " |"]
    for r in rows:
        cells = [value([c for c in configs if c[rows_key] == r and c[cols_key] == col]) for col in cols]
        lines.append(f"| {row_label(r)} | " + " | ".join(cells) + " |")
    return lines


def _order(v: Any) -> Any:
    return (0, v) if isinstance(v, (int, float)) else (1, str(v))


def _fraction(group: list[dict]) -> str:
    runs = sum(c["seeds"] for c in group)
    div = sum(c["diverged"] for c in group)
    return "0" if div == 0 else f"**{div / runs:.2f}**"


def momentum_gain(iterations: int = 10, pairs: int = 2000) -> dict[str, float]:
    """g_α of ``iterations`` FISTA iterations against the largest ratio found on sampled pairs of the paper's
    law (cold start): the report's measure of the momentum bound's slack."""
    from ...config import resolve
    from .fista_gain import fista_gain, observed_gain
    from .l1 import L1LoopBound
    bound = L1LoopBound(resolve("paper", overrides={"control.start": "cold", "control.iterations": iterations}))
    return {"iterations": iterations, "bound": fista_gain(iterations).alpha, "pairs": pairs,
            "observed": observed_gain(bound, pairs)}


def _growth_cell(group: list[dict]) -> str:
    v = [c["growth_median"] for c in group if c["growth_median"] is not None]
    return f"{np.median(v):.3g}" if v else "–"


def _amplitude_cell(group: list[dict]) -> str:
    v = [c["max_state_median"] for c in group if c["diverged"] == 0 and c["max_state_median"] is not None]
    return f"{np.median(v):.3g}" if v else "–"


def render(configs: Sequence[dict[str, Any]], l2: dict[str, dict[str, Any]], gain: dict[str, float],
           command: str) -> str:
    """docs/stability.md from the per-configuration summary, the L2 boundaries and ``momentum_gain``."""
    plants = [p for p in PLANTS if any(c["plant"] == p for c in configs)]
    by = {p: [c for c in configs if c["plant"] == p] for p in plants}
    f = {p: plant_findings(by[p]) for p in plants}
    axes = {k: sorted({c[k] for c in configs}, key=_order) for k in KEYS}
    seeds = sorted({c["seeds"] for c in configs})
    lines = [
        "# Stability of the ℓ1 loop: certificate, empirical map and the L2 boundary", "",
        f"Generated by `{command}` (the sweeps it names, one per plant): the ℓ1 loop on the "
        "exact path with θ̂ = θ (no channel: the certificate's assumptions), "
        + " / ".join(str(v) for v in sorted({c["periods"] for c in configs})) + " periods from x(0) = "
        + " / ".join(sorted({c["x0"] for c in configs})) + ", the paper's reference, over μ ∈ {" + ", ".join(_g(m) for m in axes["control.mu"]) + "}, K ∈ {"
        + ", ".join(str(k) for k in axes["control.samples"]) + "} samples, T ∈ {"
        + ", ".join(str(t) for t in axes["control.iterations"]) + "} FISTA iterations, cold and warm start, "
        f"{'/'.join(str(s) for s in seeds)} seeds (the sample draws) each. A run **diverged** when ‖x[k]‖ crossed "
        "`sim.divergence_bound` = 1e6 (it then stops). The per-configuration table is `docs/stability/summary.csv`; "
        "the method is `cosim/studies/stability/l1.py` and `cosim stability --method l1` prints it for one "
        "configuration.", "",
        "What the certificate says, strongest first:", "",
        "- **certified**: ρ(M) < 1 for every one of the C(N, K) sample sets — the one-period Lipschitz bound of T "
        "FISTA iterations (from the step 1/L, the momentum sequence and ‖Q‖) combined with x[k+1] = A_T x[k] + Γθ[k] "
        "into a small-gain condition on (x[k], θ[k−1]): incremental exponential stability, hence bounded x for every "
        "bounded reference, for every seed and every μ (no incremental bound can depend on μ: the map is "
        "positively homogeneous in (α, θ₀, μ)), with a bound on ‖x[k]‖ from x(0) and the reference's amplitude "
        "that must stay below the divergence bound;",
        "- **bounded on its draws** (cold start): along one seed's own sample draws the thresholds are taken out "
        "exactly as a disturbance of size ≤ μ/L per coordinate, the remaining linear loop keeps the sign of the "
        "feedback, and the envelope E_k ≥ ‖x[k]‖ of that seed's run is computed without running it; bounded when "
        "the linear part's products decay (rate < 1);",
        "- **unstable**: μ so large that θ[k] = 0 along the open loop from x(0) until it crosses the divergence "
        "bound — a prediction of the run.", "",
        "## Findings", ""]
    for p in plants:
        q = f[p]
        lines += [f"**{PLANTS[p]}** (`{p}`): {q['runs']} runs in {q['configs']} configurations; "
                  f"{q['diverged_runs']} runs diverged, in {q['any_diverged']} configurations "
                  f"({q['all_diverged']} with every seed diverging). "
                  f"Certified for every sample set: {q['certified']} configurations (smallest ρ(M) "
                  f"{q['rho_worst_min']:.3g}); "
                  f"bounded on all their draws: {q['bounded_all']} of the {q['cold']} cold-start configurations, "
                  f"which is {q['bounded_all_never']} of the {q['cold_never']} that never diverged "
                  f"({q['bounded_seed_runs']} seeds in all). Runs above their envelope: {q['above_envelope']}. "
                  f"Seeds the certificate calls unstable: {q['unstable_verdicts']}"
                  + (f", in {q['unstable_verdict_configs']} configurations, {q['unstable_verdict_configs_all_diverged']}"
                     " of which diverged in every seed" if q["unstable_verdicts"] else "")
                  + f". L2 on the same plant: {l2_sentence(l2[p])}.", ""]
    lines += ["Where stability is lost, and how K trades against μ:", ""]
    for p in plants:
        q = f[p]
        amp = q["amplitude"]
        lines.append(f"- `{p}`: {_diverging_text(q['diverging'])}"
                     + (f" — the same at every μ, from {_g(axes['control.mu'][0])} to {_g(axes['control.mu'][-1])}"
                        if q["diverging"] and q["mu_invariant"] else "")
                     + (f"; cold start {q['cold_diverged_runs']} diverged runs, warm start {q['warm_diverged_runs']}"
                        if q["diverging"] else "")
                     + (f". Where it stays bounded, the median largest ‖x[k]‖ is {amp[0][1]:.3g} at "
                        f"μ = {_g(amp[0][0])} and {amp[-1][1]:.3g} at μ = {_g(amp[-1][0])}" if len(amp) > 1 else "")
                     + ".")
    moved = [p for p in plants if f[p]["diverging"] and not f[p]["mu_invariant"]]
    if moved:
        lines += ["", "μ moves where stability is lost on " + ", ".join(f"`{p}`" for p in moved) + " (the tables "
                  "below by μ): past the μ that zeroes θ up to the divergence bound an open-loop unstable plant runs "
                  "open loop (the certificate's `unstable`).", ""]
    else:
        lines += ["", f"Stability is a matter of K and the iterations, not of μ, over the whole range "
                  f"{_g(axes['control.mu'][0])} … {_g(axes['control.mu'][-1])}: the ℓ1 law is positively homogeneous "
                  "in (α, θ₀, μ), so μ scales the dead zone around x = 0 (R ∝ μ) and the thresholds' share of the "
                  "motion without changing whether the fitted part holds the plant; only a μ large enough to zero θ "
                  "up to the divergence bound would (the certificate's `unstable`: "
                  + (f"{sum(f[p]['unstable_verdict_configs'] for p in plants)} configurations of this range are)"
                     if any(f[p]["unstable_verdict_configs"] for p in plants) else "no configuration of this range is)")
                  + ".", ""]
    lines += [
        "How conservative the certificate is: the worst-case small-gain condition certifies "
        + ", ".join(f"{f[p]['certified']} of {f[p]['never']} never-diverging configurations on `{p}`" for p in plants)
        + ". Its two losses are the momentum — the triangle inequality on y = (1+β)θ_j − βθ_{j−1} makes the gain "
        f"grow like 3^T: g_α = {gain['bound']:.0f} at T = {gain['iterations']}, where {gain['pairs']} sampled pairs of "
        f"the paper's law reach {gain['observed']:.3g} — and the product "
        "of norms ‖Γ‖·c_S, which forgets the sign of the feedback, so no gain bound can certify an open-loop "
        "unstable plant. Warm start is never certified: θ[k−1]'s part in the null space of Φ_S passes FISTA "
        "unchanged (g_θ ≥ 1). The envelope along the draws keeps the sign and certifies "
        + ", ".join(f"{f[p]['bounded_all_never']} of {f[p]['cold_never']} on `{p}`" for p in plants)
        + " (cold start); it is a per-seed, finite-horizon statement, and the runs never went above it. "
        "How far above the runs it is: at the smallest μ its largest E_k is "
        + ", ".join(f"{t[1]:.2f}× the runs' largest ‖x[k]‖ on `{p}` (median of {t[2]} configurations)"
                    for p in plants if (t := f[p]["tightness"]) is not None)
        + "; it loosens in proportion to μ, the thresholds' share.", ""]
    for p in plants:
        miss = f[p]["misses"]
        if not miss:
            continue
        grows = [c for c in miss if c["envelope_rate_median"] is not None and c["envelope_rate_median"] >= 1.0]
        by_T: dict[int, list] = {}
        for c in miss:
            by_T.setdefault(c["control.iterations"], []).append(c["control.mu"])
        where = "; ".join(f"T = {T} at μ ∈ {{{', '.join(_g(m) for m in sorted(set(mus)))}}}"
                          for T, mus in sorted(by_T.items()))
        grown = (f"in {len(grows)} of them the median seed's linear part itself grows along its draws (rate up to "
                 f"{max(c['envelope_rate_median'] for c in grows):.3g}) and yet no run diverges: there the "
                 "thresholds, not the fit, keep the loop bounded; " if grows else "")
        lines += [f"On `{p}` the envelope misses {len(miss)} cold configurations that never diverged ({where}): "
                  + grown + f"in {'the other ' if grows else ''}{len(miss) - len(grows)} the median seed's linear "
                  "part decays, and for some seeds E_k (the thresholds' share μ·δ included) passes the divergence "
                  "bound or their linear part grows.", ""]
    for p in plants:
        lines += [f"![{p}](figures/stability_{p}.png)", ""]
    lines += ["![L2](figures/stability_l2.png)", ""]
    for p in plants:
        cfgs = by[p]
        lines += [f"## `{p}`: {PLANTS[p]}", "", "Fraction of runs that diverged, by start and iterations (rows) and "
                  "K (columns), pooled over μ:", ""]
        for c in cfgs:
            c["start · T"] = f"{c['control.start']} · {c['control.iterations']:>3d}"
        lines += _table(cfgs, "start · T", "control.samples", _fraction)
        lines += ["", "Growth factor of ‖x[k]‖ per period (`cosim.sweep.point.state_growth`: the largest ‖x[k]‖ of the "
                  "run's second half against its first half's, per period; > 1 grows), the median over μ and seeds of each configuration's median, by start and "
                  "iterations (rows) and K (columns):", ""]
        lines += _table(cfgs, "start · T", "control.samples", _growth_cell)
        lines += ["", "Diverged fraction by μ (rows) and K (columns), pooled over starts and iterations:", ""]
        lines += _table(cfgs, "control.mu", "control.samples", _fraction, _g)
        lines += ["", "Median largest ‖x[k]‖ by μ (rows) and K (columns), over the configurations where no run "
                  "diverged:", ""]
        lines += _table(cfgs, "control.mu", "control.samples", _amplitude_cell, _g)
        lines += ["", "Cold start, seeds bounded on their draws (of " + "/".join(str(s) for s in seeds)
                  + ") by iterations (rows) and K (columns), at μ = " + _g(axes["control.mu"][1]) + "; the median "
                  "envelope rate in brackets:", ""]
        at = [c for c in cfgs if c["control.start"] == "cold" and c["control.mu"] == axes["control.mu"][1]]
        lines += _table(at, "control.iterations", "control.samples",
                        lambda g: f"{g[0]['bounded_seeds']} ({g[0]['envelope_rate_median']:.2g})" if g else "–")
        for c in cfgs:
            c.pop("start · T")
        lines.append("")
    return "\n".join(lines)


# -- figures ---------------------------------------------------------------------------------------
def plot_map(configs: Sequence[dict[str, Any]], plant: str, path: Path) -> Path:
    """One panel per (start, μ): the diverged fraction over K × iterations, the certificate marked."""
    from ..figures import _plt
    plt = _plt()
    mus = sorted({c["control.mu"] for c in configs})
    Ks = sorted({c["control.samples"] for c in configs})
    Ts = sorted({c["control.iterations"] for c in configs})
    starts = sorted({c["control.start"] for c in configs})
    fig, axes = plt.subplots(len(starts), len(mus), figsize=(1.9 * len(mus) + 1.2, 2.2 * len(starts) + 0.9),
                             sharex=True, sharey=True, squeeze=False)
    index = {(c["control.start"], c["control.mu"], c["control.samples"], c["control.iterations"]): c for c in configs}
    image = None
    for i, start in enumerate(starts):
        for j, mu in enumerate(mus):
            ax = axes[i][j]
            grid = np.full((len(Ks), len(Ts)), np.nan)
            for a, K in enumerate(Ks):
                for b, T in enumerate(Ts):
                    c = index.get((start, mu, K, T))
                    if c is None:
                        continue
                    grid[a, b] = c["diverged"] / c["seeds"]
                    if c["certified"] == "yes":
                        ax.text(b, a, "C", ha="center", va="center", fontsize=8, weight="bold", color="tab:blue")
                    elif c["bounded_seeds"] is not None and c["bounded_seeds"] == c["seeds"]:
                        ax.plot(b, a, "o", ms=4, color="tab:blue")
                    elif c["bounded_seeds"]:
                        ax.plot(b, a, "o", ms=4, mfc="none", color="tab:blue")
                    if c["unstable_seeds"]:
                        ax.plot(b, a, "x", ms=6, mew=1.5, color="tab:blue")
            image = ax.imshow(grid, origin="lower", cmap="Reds", vmin=0, vmax=1, aspect="auto")
            ax.set_xticks(range(len(Ts)), [str(t) for t in Ts], fontsize=7)
            ax.set_yticks(range(len(Ks)), [str(k) for k in Ks], fontsize=7)
            if i == 0:
                ax.set_title(f"μ = {mu:g}", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{start} start" + ("" if start == "cold" else " (no envelope)") + "\nK samples",
                              fontsize=8)
            if i == len(starts) - 1:
                ax.set_xlabel("iterations T", fontsize=8)
    fig.suptitle(f"ℓ1 loop on {PLANTS.get(plant, plant)}: fraction of seeds diverged (red)\n"
                 "C certified for every sample set · ● every seed bounded on its draws (○ some) · × certified unstable",
                 fontsize=9)
    fig.colorbar(image, ax=axes, shrink=0.8, fraction=0.015, pad=0.01, label="diverged fraction")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_l2(l2: dict[str, dict[str, Any]], mus: np.ndarray, path: Path) -> Path:
    """ρ(F(μ₂)) of the L2 loop on each plant, its crossings of 1 dotted."""
    from ..figures import _plt, _save
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for plant, b in l2.items():
        ax.loglog(mus, b["rho"], label=f"{plant}")
        for m in b["crossings"]:
            ax.axvline(m, ls=":", color=ax.lines[-1].get_color())
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("μ₂")
    ax.set_ylabel("spectral radius ρ(F)")
    ax.set_title("L2 loop on the same plants: x[k+1] = F(μ₂) x[k] + g", fontsize=10)
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(plt, fig, path)


def write_all(plant_rows: dict[str, tuple[Sequence[dict], Callable]], docs: Path, command: str, engine=None,
              progress: Callable[[int, int], None] | None = None) -> dict[str, Path]:
    """docs/stability.md, docs/stability/summary.csv and docs/figures/stability_*.png from the sweeps' rows
    (plant → (rows, the configuration of a row))."""
    certs = certificates(plant_rows, engine, progress)
    configs = [c for plant, (rows, config_of) in plant_rows.items() for c in summarise(plant, rows, certs, config_of)]
    paths = {"summary": write_summary(configs, docs / "stability" / "summary.csv")}
    configs = read_summary(paths["summary"])             # the report says what the committed table says
    l2 = l2_boundaries({p: config_of(rows[0]) for p, (rows, config_of) in plant_rows.items()}, L2_MUS)
    for plant in plant_rows:
        paths[plant] = plot_map([c for c in configs if c["plant"] == plant], plant,
                                docs / "figures" / f"stability_{plant}.png")
    paths["l2"] = plot_l2(l2, L2_MUS, docs / "figures" / "stability_l2.png")
    paths["report"] = docs / "stability.md"
    paths["report"].write_text(render(configs, l2, momentum_gain(), command) + "\n")
    return paths
