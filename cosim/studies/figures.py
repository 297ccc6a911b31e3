"""The paper's Figs. 2–4, computed from closed-loop runs and drawn with matplotlib.

    cosim figures --out DIR [PRESET | FILE.toml] [--set key=value ...] [--fmu] [--seeds N] [--quick]

Every figure is written as ``DIR/figN.png`` together with the CSV table(s) it was drawn from:

* **Fig. 2** (``fig2_l1.csv``, ``fig2_l2.csv``): RMS(e) and average sparsity ‖θ‖₀ against μ for the
  ℓ1 controller, one row per (μ, seed), drawn as the mean over seeds with a min–max band; RMS(e)
  against μ₂ for the L2-optimal controller, with the spectral radius ρ(F(μ₂)) of the L2 loop
  (``cosim.studies.stability.l2``) in every row; the region ρ(F) ≥ 1 is shaded and runs that diverged are
  marked.  The L2 controller uses all N grid points, so it does not depend on the sampling seed and
  is run once per μ₂.
* **Fig. 3** (``fig3.csv``): |θ_m[50]| over m = −M..M for ℓ1 (μ = ``control.mu``) and for L2
  (μ₂ = ``control.mu2``); the entries kept by the truncated L2 vector (as many nonzero groups as the
  ℓ1 vector of that period, ``controller.truncate_groups``) are starred.
* **Fig. 4** (``fig4.csv``): ‖e_k‖₂ in dB over k for ℓ1, L2 and truncated L2, and the sparsity
  history ‖θ[k]‖₀ of ℓ1 (and of the truncated L2, which follows it).  The truncated L2 loop uses
  the ℓ1 run's sparsity history (``control.truncation = history``), as the paper describes.

Runs use the exact LTI period map (``plant.model = exact``) unless ``--fmu`` is given, and the
paper's ideal channel (``channel.enabled = false``); ``--set`` overrides either.  Figs. 3 and 4 use
the seed ``sim.seed`` of the configuration; Fig. 2 uses seeds ``sim.seed`` … ``sim.seed + N − 1``.

The run bookkeeping (``RunCache``, ``Record``) is shared with ``cosim.studies.reproduce``; ``requests`` lists
the runs the figures read, which ``cosim figures`` runs on every local core first (``--workers``, ``--dask``).
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np

from ..model.basis import real_coordinates
from ..config import Config
from ..control.controller import truncate_groups
from .defaults import FIGURES_SEEDS
from .runs import COMPLETED, K_COEF, Record, RunCache, l1_loop, l2_loop, planned_runs

#: μ and μ₂ sweeps: {1, 2, 3, 5, 7} × decade, 1e-4 … 1e-1 (contains the paper's 0.002 and 0.0005).
SWEEP = np.array(sorted({round(a * 10.0 ** e, 12) for e in range(-4, -1) for a in (1, 2, 3, 5, 7)} | {0.1}))
QUICK_SWEEP = np.array([1e-4, 1e-3, 2e-3, 1e-1])


# -- data of each figure ---------------------------------------------------------------------------
def requests(cfg: Config, mus: Sequence[float], seeds: Sequence[int]) -> list[tuple[Config, str]]:
    """The runs the figures read (``RunCache.fill`` runs them first on an engine)."""
    plain = [l1_loop(cfg, mu, seed) for mu in mus for seed in seeds] + [l2_loop(cfg, m) for m in mus]
    plain += [l1_loop(cfg), l2_loop(cfg)]
    return [(c, "plain") for c in plain] + [(cfg, "trunc-history")]


def fig2_l1_rows(cache: RunCache, cfg: Config, mus: Sequence[float], seeds: Sequence[int]) -> list[dict]:
    rows = []
    conv = cfg["metrics.nonzero_count"]
    for mu in mus:
        for seed in seeds:
            rec = cache.get(l1_loop(cfg, mu, seed))
            rows.append({"mu": float(mu), "seed": int(seed), "verdict": rec.verdict, "periods": rec.periods,
                         "rms": rec.rms, "average_sparsity": float(np.mean(rec.nonzeros(conv)))
                         if rec.periods else float("nan")})
    return rows


def fig2_l2_rows(cache: RunCache, cfg: Config, mu2s: Sequence[float]) -> list[dict]:
    from .stability.l2 import L2LoopMap
    loop = L2LoopMap(cfg)
    rows = []
    for mu2 in mu2s:
        rec = cache.get(l2_loop(cfg, mu2))
        rows.append({"mu2": float(mu2), "verdict": rec.verdict, "periods": rec.periods, "rms": rec.rms,
                     "rho": loop.spectral_radius(float(mu2))})
    return rows


def rho_curve(cfg: Config, lo: float, hi: float, n: int = 200) -> tuple[np.ndarray, np.ndarray, list[float]]:
    from .stability.l2 import L2LoopMap, critical_mu2
    loop = L2LoopMap(cfg)
    mus = np.logspace(np.log10(lo), np.log10(hi), n)
    return mus, np.array([loop.spectral_radius(m) for m in mus]), critical_mu2(loop)


def truncated_kept(theta: np.ndarray, kind: str, keep: int) -> np.ndarray:
    """Boolean mask of the coefficients of θ kept by ``truncate_groups`` (θ in the basis coordinates)."""
    real = real_coordinates(theta, kind)
    kept_real = truncate_groups(real, kind, keep)
    if kind == "real":
        return kept_real != 0
    g = np.concatenate([[kept_real[0] != 0], (kept_real[1::2] != 0) | (kept_real[2::2] != 0)])  # m = 0..M
    return np.concatenate([g[:0:-1], g])  # positions m + M, m = −M..M


def fig3_rows(cache: RunCache, cfg: Config, k: int = K_COEF) -> list[dict]:
    l1 = cache.get(l1_loop(cfg))
    l2 = cache.get(l2_loop(cfg))
    kind = cfg["basis.kind"]
    N = cfg.n_coeffs
    M = (N - 1) // 2
    th1 = l1.theta_k if l1.theta_k is not None else np.full(N, np.nan)
    th2 = l2.theta_k if l2.theta_k is not None else np.full(N, np.nan)
    keep = int(l1.groups[k]) if l1.periods > k else 0
    kept = truncated_kept(th2, kind, keep) if l2.theta_k is not None else np.zeros(N, bool)
    index = np.arange(-M, M + 1) if kind == "complex" else np.arange(N)
    th1, th2 = np.asarray(th1, dtype=complex), np.asarray(th2, dtype=complex)
    return [{"m" if kind == "complex" else "j": int(i), "abs_theta_l1": float(abs(a)), "abs_theta_l2": float(abs(b)),
             "kept_by_truncated_l2": int(c), "theta_l1_re": float(a.real), "theta_l1_im": float(a.imag),
             "theta_l2_re": float(b.real), "theta_l2_im": float(b.imag)}
            for i, a, b, c in zip(index, th1, th2, kept)]


def fig4_rows(cache: RunCache, cfg: Config) -> list[dict]:
    conv = cfg["metrics.nonzero_count"]
    l1 = cache.get(l1_loop(cfg))
    l2 = cache.get(l2_loop(cfg))
    tr = cache.get(cfg, "trunc-history")
    rows = []
    for k in range(cfg["sim.periods"]):
        def at(rec: Record, arr):
            return float(arr[k]) if k < rec.periods else float("nan")
        rows.append({"k": k, "e_db_l1": at(l1, l1.error_db), "e_db_l2": at(l2, l2.error_db),
                     "e_db_l2_truncated": at(tr, tr.error_db), "nonzeros_l1": at(l1, l1.nonzeros(conv)),
                     "nonzeros_l2_truncated": at(tr, tr.nonzeros(conv))})
    return rows


# -- files -----------------------------------------------------------------------------------------
def write_csv(path: Path, rows: list[dict]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in row.items()})
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _band(rows: list[dict], xkey: str, ykey: str):
    xs = sorted({r[xkey] for r in rows})
    ys = [np.array([r[ykey] for r in rows if r[xkey] == x and r["verdict"] in COMPLETED]) for x in xs]
    keep = [i for i, y in enumerate(ys) if y.size]
    xs = np.array(xs)[keep]
    ys = [ys[i] for i in keep]
    return xs, np.array([y.mean() for y in ys]), np.array([y.min() for y in ys]), np.array([y.max() for y in ys])


def unstable_intervals(mus: np.ndarray, rhos: np.ndarray, crossings: Sequence[float]) -> list[tuple[float, float]]:
    """μ₂ intervals of [mus[0], mus[-1]] where ρ(F) ≥ 1, bounded by the exact crossings."""
    edges = [float(mus[0])] + [c for c in crossings if mus[0] < c < mus[-1]] + [float(mus[-1])]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (mus >= a) & (mus <= b)
        if inside.any() and np.median(rhos[inside]) >= 1.0:
            out.append((a, b))
    return out


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_fig2(path: Path, l1_rows, l2_rows, rho: tuple, cfg: Config) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 8.4), sharex=True)
    n_seeds = len({r["seed"] for r in l1_rows})
    x, m, lo, hi = _band(l1_rows, "mu", "rms")
    ax = axes[0]
    ax.fill_between(x, lo, hi, alpha=0.3, label=f"min–max over {n_seeds} seed(s)")
    ax.semilogx(x, m, "o-", label="ℓ1 (FISTA), mean")
    if len(m):
        i = int(np.argmin(m))
        ax.plot(x[i], m[i], "r*", ms=12, label=f"argmin μ = {x[i]:g}")
    ax.axvline(cfg["control.mu"], color="k", ls=":", lw=0.8)
    ax.set_ylabel("RMS(e)")
    ax.set_title("Fig. 2: regularisation vs RMS tracking error and average sparsity")
    ax.legend(fontsize=8)
    x, m, lo, hi = _band(l1_rows, "mu", "average_sparsity")
    ax = axes[1]
    ax.fill_between(x, lo, hi, alpha=0.3)
    ax.semilogx(x, m, "o-", color="C1", label="ℓ1, mean average sparsity")
    ax.axvline(cfg["control.mu"], color="k", ls=":", lw=0.8)
    ax.set_ylabel(f"average ‖θ‖₀ ({cfg['metrics.nonzero_count']})")
    ax.legend(fontsize=8)
    ax = axes[2]
    mus, rhos, crossings = rho
    for i, (a, b) in enumerate(unstable_intervals(mus, rhos, crossings)):
        ax.axvspan(a, b, color="r", alpha=0.15, label="ρ(F) ≥ 1 (unstable)" if i == 0 else None)
    ok = [r for r in l2_rows if r["verdict"] in COMPLETED]
    bad = [r for r in l2_rows if r["verdict"] not in COMPLETED]
    ax.loglog([r["mu2"] for r in ok], [r["rms"] for r in ok], "s-", color="C2", label="L2-optimal")
    if bad:
        top = max([r["rms"] for r in ok], default=1.0)
        ax.plot([r["mu2"] for r in bad], [top] * len(bad), "rx", ms=9, label="run diverged")
    for c in crossings:
        ax.axvline(c, color="r", ls="--", lw=0.8)
        ax.annotate(f"ρ(F) = 1 at μ₂ = {c:.3g}", (c, 0.95), xycoords=("data", "axes fraction"),
                    xytext=(4, 0), textcoords="offset points", fontsize=8, va="top", color="r")
    ax.set_xlabel("μ (ℓ1) / μ₂ (L2)")
    ax.set_ylabel("RMS(e)")
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_fig3(path: Path, rows, cfg: Config) -> Path:
    plt = _plt()
    xkey = "m" if "m" in rows[0] else "j"
    x = np.array([r[xkey] for r in rows])
    a1 = np.array([r["abs_theta_l1"] for r in rows])
    a2 = np.array([r["abs_theta_l2"] for r in rows])
    kept = np.array([r["kept_by_truncated_l2"] for r in rows], bool)
    conv = cfg["metrics.nonzero_count"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=False)
    nz = a1 != 0
    re1 = np.array([r["theta_l1_re"] for r in rows])
    im1 = np.array([r["theta_l1_im"] for r in rows])
    parts = int(np.count_nonzero(re1) + np.count_nonzero(im1))
    axes[0].stem(x[nz], a1[nz], basefmt=" ")
    what = f"{int(nz.sum())} nonzero entries" + (f", {parts} nonzero parts" if xkey == "m" else "")
    axes[0].set_title(f"(a) proposed ℓ1, k = {K_COEF}: {what}", fontsize=10)
    axes[1].stem(x, a2, basefmt=" ", linefmt="C2-", markerfmt="C2o")
    axes[1].plot(x[kept], a2[kept], "r*", ms=12, label=f"kept by truncated L2 ({int(kept.sum())} entries)")
    axes[1].set_title(f"(b) conventional L2, k = {K_COEF}: {int(np.count_nonzero(a2))} nonzero entries",
                      fontsize=10)
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel(xkey)
        ax.set_ylabel(f"|θ_{xkey}[{K_COEF}]|")
        ax.set_xlim(x[0] - 1, x[-1] + 1)
    fig.suptitle(f"Fig. 3 (μ = {cfg['control.mu']:g}, μ₂ = {cfg['control.mu2']:g}; ‖θ‖₀ counts {conv})", fontsize=9)
    return _save(plt, fig, path)


def plot_fig4(path: Path, rows, cfg: Config) -> Path:
    plt = _plt()
    k = [r["k"] for r in rows]
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    axes[0].plot(k, [r["e_db_l1"] for r in rows], "-", label="proposed ℓ1")
    axes[0].plot(k, [r["e_db_l2"] for r in rows], "--", label="L2-optimal")
    axes[0].plot(k, [r["e_db_l2_truncated"] for r in rows], "-.", label="truncated L2 (same data size)")
    axes[0].set_ylabel("‖e_k‖₂ (dB)")
    axes[0].set_title("Fig. 4: tracking error and sparsity history")
    axes[0].legend(fontsize=8)
    axes[1].step(k, [r["nonzeros_l1"] for r in rows], where="mid", label="ℓ1")
    axes[1].set_ylabel(f"‖θ[k]‖₀ ({cfg['metrics.nonzero_count']})")
    axes[1].set_xlabel("k")
    axes[1].legend(fontsize=8)
    return _save(plt, fig, path)


# -- driver ----------------------------------------------------------------------------------------
def make_figures(cfg: Config, out: Path, seeds: int = FIGURES_SEEDS, quick: bool = False,
                 quiet: bool = False, engine=None) -> dict[str, Path]:
    """Compute and write Figs. 2–4 (PNG + CSV) into ``out``; returns the written paths.  The closed-loop runs
    run on ``engine`` when one is given (``RunCache.fill``), else one at a time here: the same files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mus = QUICK_SWEEP if quick else SWEEP
    seed_list = [cfg["sim.seed"] + i for i in range(1 if quick else max(1, seeds))]
    with planned_runs(requests(cfg, mus, seed_list), "figures", quiet, engine) as cache:
        l1_rows = fig2_l1_rows(cache, cfg, mus, seed_list)
        l2_rows = fig2_l2_rows(cache, cfg, mus)
        f3 = fig3_rows(cache, cfg)
        f4 = fig4_rows(cache, cfg)
    rho = rho_curve(cfg, float(mus[0]), float(mus[-1]), 60 if quick else 200)
    paths = {
        "fig2_l1.csv": write_csv(out / "fig2_l1.csv", l1_rows),
        "fig2_l2.csv": write_csv(out / "fig2_l2.csv", l2_rows),
        "fig3.csv": write_csv(out / "fig3.csv", f3),
        "fig4.csv": write_csv(out / "fig4.csv", f4),
        "fig2.png": plot_fig2(out / "fig2.png", l1_rows, l2_rows, rho, cfg),
        "fig3.png": plot_fig3(out / "fig3.png", f3, cfg),
        "fig4.png": plot_fig4(out / "fig4.png", f4, cfg),
    }
    return paths
