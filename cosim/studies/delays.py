"""What the link's time does to the loop: RMS error against link rate and against a fixed delay, with and
without delay compensation (``cosim delays``; the findings in ``docs/delays.md`` are generated here).

Every point is an ordinary closed-loop run (``cosim.loop.run``, exact LTI path, the paper's preset and
channel) at several seeds (the seed draws the controller's samples and the link's randomness):

* **rate sweep** — ``channel.rate_bps`` from infinite down to where a frame no longer fits in a period;
  the actuation delay is then the frame's serialisation (it varies with θ[k]'s size), so the
  compensated controller estimates it (``control.delay_compensation = measured``);
* **delay sweep** — ``channel.delay_s`` = d from 0 to T at an infinite rate; the compensated controller
  is told d (``fixed``).

Compensation is run with both fitting windows (``control.delay_window`` = action, period).  A few points
are re-run on the FMU plant to show the exact path stands for it.  The figure shows the mean over seeds
with the min–max band, the ideal channel's RMS, and the RMS of doing nothing (u = 0: the RMS of r).
"""
from __future__ import annotations

import csv
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..verdict import CLEARLY
from .defaults import DELAYS_SEEDS
from .runs import COMPLETED

RATES = [None, 16000.0, 8000.0, 4000.0, 2000.0, 1000.0, 500.0, 250.0, 150.0, 100.0]
QUICK_RATES = [None, 2000.0, 250.0]
DELAY_FRACTIONS = [0, 1 / 64, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 3 / 8, 1 / 2, 5 / 8, 3 / 4, 7 / 8, 1]
QUICK_DELAY_FRACTIONS = [0, 1 / 16, 1 / 2]
VARIANTS = {"none": {}, "action": {"control.delay_window": "action"}, "period": {"control.delay_window": "period"}}
BASE = {"plant.model": "exact"}
FMU_CHECKS = [("rate", 2000.0), ("delay", 1 / 8)]


@dataclass
class Point:
    sweep: str                 # "rate" | "delay"
    value: float | None        # rate in bit/s (None = infinite) or delay in s
    variant: str               # none | action | period
    rms: list[float] = field(default_factory=list)
    verdicts: list[str] = field(default_factory=list)
    delay_mean: list[float] = field(default_factory=list)   # mean actuation delay over the periods applied
    not_arrived: list[int] = field(default_factory=list)    # periods whose θ̂ never arrived

    @property
    def mean(self) -> float:
        return float(np.mean(self.rms))

    @property
    def spread(self) -> tuple[float, float]:
        return float(np.min(self.rms)), float(np.max(self.rms))


def overrides(sweep: str, value: float | None, variant: str) -> dict[str, Any]:
    o = dict(BASE)
    if sweep == "rate":
        o["channel.rate_bps"] = value
        if variant != "none":
            o.update({"control.delay_compensation": "measured", **VARIANTS[variant]})
    else:
        o["channel.delay_s"] = value
        if variant != "none":
            o.update({"control.delay_compensation": "fixed", "control.delay_s": value, **VARIANTS[variant]})
    return o


def one_run(cfg: Config):
    """(Result, mean actuation delay, periods whose θ̂ never arrived); an error is that run's verdict.
    One BLAS thread (``cosim.blas``), as the sweep engine's workers: the same report everywhere."""
    from ..blas import single_threaded
    from ..loop import run
    from ..results import Result
    single_threaded()
    try:
        res = run(cfg)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
        res = Result(config=cfg, verdict="failed", message=f"{type(err).__name__}: {err}")
    d = [t.actuation_delay_s for t in res.timing if t.actuation_delay_s is not None]
    return res, float(np.mean(d)) if d else math.nan, len(res.timing) - len(d)


@dataclass
class Study:
    points: list[Point]
    ideal_rms: float
    zero_input_rms: float
    fmu_checks: list[dict[str, Any]]
    seeds: list[int]
    seconds: float
    command: str
    period: float
    periods: int

    def of(self, sweep: str, variant: str) -> list[Point]:
        return [p for p in self.points if p.sweep == sweep and p.variant == variant]


def run_study(base: Config, seeds: int = DELAYS_SEEDS, quick: bool = False, quiet: bool = False,
              command: str = "cosim delays", fmu: bool = True) -> Study:
    from .runs import progress_bar
    t0 = time.perf_counter()
    T = base["sim.period"]
    seed_list = [base["sim.seed"] + i for i in range(1 if quick else max(1, seeds))]
    rates = QUICK_RATES if quick else RATES
    delays = [f * T for f in (QUICK_DELAY_FRACTIONS if quick else DELAY_FRACTIONS)]
    plan = [("rate", r) for r in rates] + [("delay", d) for d in delays]
    points = [Point(s, v, var) for s, v in plan for var in VARIANTS]
    bar = progress_bar(len(points) * len(seed_list) + (len(FMU_CHECKS) * 2 if fmu else 0), "delay study", quiet)
    try:
        for p in points:
            for seed in seed_list:
                res, dmean, lost = one_run(base.replace(**overrides(p.sweep, p.value, p.variant),
                                                        **{"sim.seed": seed}))
                p.rms.append(res.rms if res.periods else math.nan)
                p.verdicts.append(res.verdict)
                p.delay_mean.append(dmean)
                p.not_arrived.append(lost)
                bar.update(1)
        checks = []
        for sweep, v in (FMU_CHECKS if fmu else []):
            value = v if sweep == "rate" else v * T
            row: dict[str, Any] = {"sweep": sweep, "value": value}
            for model in ("exact", "fmu"):
                cfg = base.replace(**{**overrides(sweep, value, "none"), "plant.model": model})
                row[model] = one_run(cfg)[0].rms
                bar.update(1)
            checks.append(row)
    finally:
        bar.close()
    from ..assemble import reference_function
    from ..loop import run
    ideal = run(base.replace(**BASE, **{"channel.enabled": False})).rms
    r = reference_function(base)
    t = np.linspace(0.0, base["sim.periods"] * T, 200_001)
    zero_rms = float(np.sqrt(np.mean(r(t) ** 2)))
    return Study(points, ideal, zero_rms, checks, seed_list, time.perf_counter() - t0, command, T, base["sim.periods"])


# ------------------------------------------------------------------------------------------- outputs
def write_csv(study: Study, path: Path) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sweep", "value", "variant", "seed", "rms", "verdict", "mean_actuation_delay_s",
                    "periods_not_arrived"])
        for p in study.points:
            for seed, rms, v, d, n in zip(study.seeds, p.rms, p.verdicts, p.delay_mean, p.not_arrived):
                w.writerow([p.sweep, "inf" if p.value is None else f"{p.value:.6g}", p.variant, seed,
                            f"{rms:.9g}", v, f"{d:.6g}", n])
    return path


def plot(study: Study, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    labels = {"none": "uncompensated", "action": "compensated (action window)",
              "period": "compensated (period window)"}
    for ax, sweep in zip(axes, ("rate", "delay")):
        for variant in VARIANTS:
            pts = study.of(sweep, variant)
            if sweep == "rate":   # infinite rate drawn at the right end
                top = max(p.value for p in pts if p.value is not None) * 2
                xs = [top if p.value is None else p.value for p in pts]
            else:
                xs = [p.value for p in pts]
            mean = [p.mean for p in pts]
            lo, hi = zip(*(p.spread for p in pts))
            line, = ax.plot(xs, mean, marker="o", ms=3, label=labels[variant])
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.axhline(study.ideal_rms, color="k", ls=":", lw=1, label=f"ideal channel, seed {study.seeds[0]}")
        ax.axhline(study.zero_input_rms, color="0.5", ls="--", lw=1, label="u = 0 (RMS of r)")
        ax.set_yscale("log")
        ax.set_ylabel("RMS error")
        if sweep == "rate":
            ax.set_xscale("log")
            ax.set_xlabel("link rate [bit/s] (rightmost: infinite)")
            ax.set_title("RMS against link rate")
        else:
            ax.set_xlabel("fixed link delay d [s]")
            ax.set_title("RMS against a fixed delay (0 … T)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"ℓ1 loop (paper preset, exact path), mean and min–max over {len(study.seeds)} seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _fmt(p: Point) -> str:
    lo, hi = p.spread
    # seeds whose verdict is not 'ok': 'poor' (no clear gain over u = 0, cosim.verdict), 'unstable', 'failed'
    counts = {v: p.verdicts.count(v) for v in ("poor", "unstable", "failed") if v in p.verdicts}
    return f"{p.mean:.4g} [{lo:.4g}, {hi:.4g}]" + (" (" + ", ".join(f"{n} {v}" for v, n in counts.items()) + ")"
                                                  if counts else "")


def _value(sweep: str, v: float | None, T: float) -> str:
    if sweep == "rate":
        return "∞" if v is None else f"{v:g}"
    return f"{v:.4g} ({v / T:.3g} T)"


def findings(study: Study) -> list[str]:
    """The study's conclusions in words, each computed from the numbers (one paragraph per sweep)."""
    out = []
    T = study.period
    for sweep, unit in (("rate", "bit/s"), ("delay", "s")):
        none, act, per = (study.of(sweep, v) for v in VARIANTS)
        delayed = [i for i, p in enumerate(none) if p.value not in (None, 0.0)]
        worst = max(none, key=lambda p: p.mean)
        total = len(study.seeds) * study.periods
        as_bad = [p for p in none if p.mean >= 0.99 * study.zero_input_rms
                  or any(v not in COMPLETED for v in p.verdicts)]
        some = [p for p in none if sum(p.not_arrived)]
        most = [p for p in none if sum(p.not_arrived) > total / 2]
        text = (f"**{'Link rate' if sweep == 'rate' else 'Fixed delay'}, uncompensated:** the RMS error grows from "
                f"{none[0].mean:.4g} to {worst.mean:.4g} (at {_value(sweep, worst.value, T)} {unit})")
        if some:
            text += (f"; commands start to miss their period at {_value(sweep, some[0].value, T)} {unit} "
                     f"({sum(some[0].not_arrived)} of {total} periods)")
        if most:
            text += (f"; at {_value(sweep, most[0].value, T)} {unit} most miss it ({sum(most[0].not_arrived)} of "
                     f"{total})")
        text += (f"; from {_value(sweep, as_bad[0].value, T)} {unit} on the loop is no better than doing nothing "
                 f"(u = 0, RMS {study.zero_input_rms:.3g}, within 1 %)" if as_bad else
                 f"; it stays below doing nothing (u = 0, RMS {study.zero_input_rms:.3g}) over the whole range")
        out.append(text + ".")
        for name, comp in (("action", act), ("period", per)):
            ratios = [comp[i].mean / none[i].mean for i in delayed]
            better = sum(r < 1 for r in ratios)
            i_best = delayed[int(np.argmin(ratios))]
            out.append(f"- Compensated ({name} window): lower mean RMS at {better} and higher at "
                       f"{len(ratios) - better} of the {len(ratios)} delayed points; the ratio to uncompensated "
                       f"ranges from {min(ratios):.3g} (at {_value(sweep, none[i_best].value, T)} {unit}) to "
                       f"{max(ratios):.3g}.")
        out.append("")
    return out


def render(study: Study) -> str:
    T = study.period
    lines = ["# Delays that act on the plant: RMS against link rate and delay", "",
             f"Generated by `{study.command}` ({sum(len(p.rms) for p in study.points)} runs in "
             f"{study.seconds:.0f} s, {platform.python_implementation()} {platform.python_version()}; the time is "
             "this machine's and not compared by the tests). Paper preset, exact LTI path, the paper's channel "
             "(float32 codec) with the link changed as the rows say; θ̂[k] acts from the knot at or after its "
             f"arrival, the previous command plays before (channel.dropout = hold). Each cell: mean [min, max] of "
             f"the RMS error over the {len(study.seeds)} seed(s) {', '.join(map(str, study.seeds))}, with the seeds "
             f"whose verdict is not ok in brackets (poor: the RMS is not {1 - CLEARLY:.0%} below the open loop's, "
             "or the error grows; unstable).", "",
             f"Ideal channel (channel.enabled = false), seed {study.seeds[0]}: RMS {study.ideal_rms:.4g}. Doing nothing (u = 0): RMS of r = {study.zero_input_rms:.4g}.",
             "", "![RMS against link rate and delay](delays.png)", "", "## Findings", ""]
    lines += findings(study)[:-1]
    for sweep, head in (("rate", "link rate [bit/s]"), ("delay", "delay d [s]")):
        lines += ["", f"## {'Link rate' if sweep == 'rate' else 'Fixed delay'}", "",
                  f"| {head} | mean actuation delay [s] | uncompensated | compensated, action window | "
                  "compensated, period window |", "| --- | --- | --- | --- | --- |"]
        none, act, per = (study.of(sweep, v) for v in VARIANTS)
        for n, a, p in zip(none, act, per):
            finite = [v for v in n.delay_mean if np.isfinite(v)]
            d = float(np.mean(finite)) if finite else math.nan
            lost = sum(n.not_arrived)
            dtext = ("never arrives" if not np.isfinite(d) else f"{d:.4g}") + (f" ({lost} periods lost)" if lost else "")
            lines.append(f"| {_value(sweep, n.value, T)} | {dtext} | {_fmt(n)} | {_fmt(a)} | {_fmt(p)} |")
    if study.fmu_checks:
        lines += ["", "## The FMU plant at a few points (uncompensated, first seed)", "",
                  "| sweep | value | RMS, exact path | RMS, FMU (CS, FOH) | relative difference |",
                  "| --- | --- | --- | --- | --- |"]
        for c in study.fmu_checks:
            lines.append(f"| {c['sweep']} | {_value(c['sweep'], c['value'], T)} | {c['exact']:.9g} | {c['fmu']:.9g} | "
                         f"{abs(c['fmu'] - c['exact']) / c['exact']:.2g} |")
    lines += ["", "How the compensation works and why it can lose: `cosim/control/controller.py` "
              "(`DelayCompensation`); the L2 loop's stability with delay: `cosim stability --delay`.", ""]
    return "\n".join(lines)


def write_all(study: Study, out: Path, doc: Path | None = None) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": write_csv(study, out / "delays.csv"), "png": plot(study, out / "delays.png")}
    doc = doc or out / "delays.md"
    doc.write_text(render(study))
    paths["md"] = doc
    return paths
