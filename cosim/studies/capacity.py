"""How many loops one medium carries: the capacity study (``cosim capacity``, docs/fleet.md).

For each plant mix, controller variant, medium kind and seed, the *capacity* is the largest fleet size
N ≤ ``N_MAX`` at which every loop of a fleet of N keeps its RMS within ``TOLERANCE`` (10 %) of the same loop
alone on the same medium — the cost of sharing the medium, not of its rate (a loop alone on R bit/s
already pays R's serialisation delay; that reference is computed for every loop).  Loop i of a fleet:
plant ``mix[i mod len(mix)]``, ``sim.seed`` = 1000·seed + i, its phase uniform in [0, T) from the seed's
generator (loops are not synchronised), ``PERIODS`` periods on the exact path.  N is searched by doubling
then bisection, which assumes that a size that fails is followed by sizes that fail (more loops never make
the medium less busy): the study reports the first failure it met with its reason.

Every loop sends its PLANT_STATE frame (x[k] as doubles) every period over the same medium, whatever its
controller: the findings say where the θ packets' size decides the capacity and where the state frames and
the 28-byte IP/UDP headers do.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

RATE_BPS = 4000.0
PERIODS = 30
N_MAX = 24
TOLERANCE = 0.10
SEEDS = (1, 2, 3, 4, 5)
#: the plant mixes: the paper's plant alone, and the paper's, the slow and the resonant preset in turn
MIXES = {"paper": ("paper",), "mix": ("paper", "slow", "resonant")}
#: the controller and its packets: ℓ1 with float32 values (the paper's), ℓ1 with the trade-off study's best
#: quantised codec (docs/tradeoff.md: μ = 0.001, uniform b = 5, enumerative index, 32-bit budget), dense L2,
#: L2 truncated to the ℓ1 vector's size
VARIANTS = {
    "l1-float32": {},
    "l1-uniform5": {"control.mu": 0.001, "channel.value_coding": "uniform", "channel.value_bits": 5,
                    "channel.index_coding": "enumerative", "channel.budget_bits": 32},
    "l2": {"control.method": "l2"},
    "l2-truncated": {"control.method": "l2-truncated"},
}
#: each medium kind at RATE_BPS; slots of 5 ms (csma, try_once_discard), 0.4 s (tdma: one state frame, 1384 bits,
#: fits a slot), a 5 ms token
MEDIA = {
    "shared_fifo": {},
    "priority": {"policy": "edf"},
    "tdma": {"slot_s": 0.4},
    "round_robin": {"token_s": 0.005},
    "csma": {"slot_s": 0.005},
    "try_once_discard": {"slot_s": 0.005},
}


@dataclass(frozen=True)
class Task:
    mix: str
    variant: str
    medium: str
    seed: int
    periods: int = PERIODS
    n_max: int = N_MAX


def tasks(mixes: Iterable[str] = MIXES, variants: Iterable[str] = VARIANTS, media: Iterable[str] = MEDIA,
          seeds: Sequence[int] = SEEDS, periods: int = PERIODS, n_max: int = N_MAX) -> list[Task]:
    return [Task(m, v, k, s, periods, n_max) for m in mixes for v in variants for k in media for s in seeds]


def loop_entries(task: Task, n: int) -> list[dict[str, Any]]:
    """The fleet spec's [[loop]] tables of the first n loops of ``task`` (the same loops at every n)."""
    from ..config import PRESETS, resolve
    mix = MIXES[task.mix]
    phases = np.random.default_rng(task.seed).random(task.n_max)
    out = []
    for i in range(n):
        preset = mix[i % len(mix)]
        assert preset in PRESETS
        T = resolve(preset)["sim.period"]
        out.append({"config": preset, "name": f"{preset}{i}", "phase_s": float(phases[i] * T),
                    "set": {"plant.model": "exact", "sim.periods": task.periods, "sim.open_loop": False,
                            "sim.seed": 1000 * task.seed + i, **VARIANTS[task.variant]}})
    return out


def medium_of(task: Task) -> dict[str, Any]:
    return {"kind": task.medium, "rate_bps": RATE_BPS, "seed": task.seed, **MEDIA[task.medium]}


def fleet_of(task: Task, n: int):
    from .. import fleet
    return fleet.parse({"name": f"{task.mix}/{task.variant}/{task.medium}", "medium": medium_of(task),
                        "loop": loop_entries(task, n)}, "capacity")


class Alone:
    """Each loop's RMS alone on the task's medium, computed once per loop."""

    def __init__(self, task: Task):
        self.task, self.rms = task, {}

    def __call__(self, i: int) -> float:
        if i not in self.rms:
            from .. import fleet
            one = loop_entries(self.task, i + 1)[i]
            spec = fleet.parse({"medium": medium_of(self.task), "loop": [{**one, "phase_s": 0.0}]}, "alone")
            self.rms[i] = fleet.run(spec, alone=False).results[0].rms
        return self.rms[i]


def verdict_at(task: Task, n: int, alone: Alone) -> tuple[bool, str, dict[str, float]]:
    """Does a fleet of n loops keep every loop within the tolerance of its RMS alone?  (ok, why not, figures)"""
    from .. import fleet
    fr = fleet.run(fleet_of(task, n), alone=False)
    worst, why = 0.0, ""
    for i, r in enumerate(fr.results):
        if r.verdict not in ("ok", "poor") or not math.isfinite(r.rms):
            return False, f"loop {i} {r.verdict}", {"utilisation": fr.utilisation() or 0.0, "worst": math.inf}
        ratio = r.rms / alone(i)
        if ratio > worst:
            worst, why = ratio, f"loop {i} at {ratio:.3f}× its RMS alone"
    bits = [r.extra["channel"]["mean_wire_bits"] for r in fr.results]
    return worst <= 1 + TOLERANCE, why, {"utilisation": fr.utilisation() or 0.0, "worst": worst,
                                         "theta_wire_bits": float(np.mean(bits)),
                                         "max_rms": max(r.rms for r in fr.results)}


def capacity(task: Task) -> dict[str, Any]:
    """The largest fleet size within the tolerance (module docstring), found by doubling then bisection;
    a module-level function, so that the sweep engine's workers can run it."""
    from ..blas import single_threaded
    single_threaded()
    alone = Alone(task)
    good, bad, seen = 0, None, {}
    n = 1
    while n <= task.n_max:
        seen[n] = verdict_at(task, n, alone)
        if not seen[n][0]:
            bad = n
            break
        good = n
        n *= 2
    if bad is None and good < task.n_max:
        seen[task.n_max] = verdict_at(task, task.n_max, alone)
        if seen[task.n_max][0]:
            good = task.n_max
        else:
            bad = task.n_max
    while bad is not None and bad - good > 1:
        mid = (good + bad) // 2
        seen[mid] = verdict_at(task, mid, alone)
        if seen[mid][0]:
            good = mid
        else:
            bad = mid
    at = seen.get(good, (True, "", {"utilisation": 0.0, "worst": 1.0, "theta_wire_bits": math.nan}))[2]
    failed = seen[bad] if bad is not None else None
    return {"mix": task.mix, "variant": task.variant, "medium": task.medium, "seed": task.seed,
            "capacity": good, "limit": task.n_max, "first_failure": bad if bad is not None else "",
            "failure": failed[1] if failed else f"none up to {task.n_max}",
            "utilisation_at_capacity": at["utilisation"], "worst_ratio_at_capacity": at.get("worst", math.nan),
            "theta_wire_bits": at.get("theta_wire_bits", math.nan), "max_rms_at_capacity": at.get("max_rms", math.nan),
            "rms_alone": alone(0), "periods": task.periods, "rate_bps": RATE_BPS}


# -- the study on an engine, and its report -----------------------------------------------------------------
COLUMNS = ("mix", "variant", "medium", "seed", "capacity", "limit", "first_failure", "failure",
           "utilisation_at_capacity", "worst_ratio_at_capacity", "theta_wire_bits", "max_rms_at_capacity", "rms_alone",
           "periods", "rate_bps")
TEXT = ("mix", "variant", "medium", "failure", "first_failure")
INTEGERS = ("seed", "capacity", "limit", "periods")


def run_study(engine=None, quick: bool = False, progress=None) -> list[dict[str, Any]]:
    """Every task's capacity, on ``engine`` (``cosim.sweep.engine``, made by the command) or here; ``quick``:
    the paper mix, two variants, two media, two seeds, 20 periods (a smoke test)."""
    todo = (tasks(("paper",), ("l1-float32", "l2"), ("shared_fifo", "tdma"), (1, 2), periods=20, n_max=8)
            if quick else tasks())
    rows: list[dict[str, Any] | None] = [None] * len(todo)
    if engine is None:
        for i, t in enumerate(todo):
            rows[i] = capacity(t)
            if progress:
                progress(i + 1, len(todo))
    else:
        for done, (i, row) in enumerate(engine.map(capacity, todo), 1):
            rows[i] = row
            if progress:
                progress(done, len(todo))
    return rows


def state_frame_bits() -> int:
    """Wire bits of one PLANT_STATE frame of the paper's plant (with the IP/UDP headers)."""
    from .. import fleet
    spec = fleet.parse({"medium": {"kind": "shared_fifo"}, "loop": [{"set": {"plant.model": "exact", "sim.periods": 1,
                                                                           "sim.open_loop": False}}]}, "state")
    fr = fleet.run(spec, alone=False)
    return 8 * next(f.wire_bytes for f in fr.medium.timeline() if f.port == "state")


def cells(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str, str], list[int]]:
    out: dict[tuple[str, str, str], list[int]] = {}
    for r in rows:
        out.setdefault((r["mix"], r["variant"], r["medium"]), []).append(int(r["capacity"]))
    return out


def cell_text(caps: list[int]) -> str:
    return f"{np.mean(caps):.3g} [{min(caps)}, {max(caps)}]"


def findings(rows: Sequence[dict[str, Any]], state_bits: int) -> list[str]:
    c = cells(rows)
    mixes = sorted({r["mix"] for r in rows}, key=list(MIXES).index)
    media = sorted({r["medium"] for r in rows}, key=list(MEDIA).index)
    variants = sorted({r["variant"] for r in rows}, key=list(VARIANTS).index)
    out = []
    bits = {v: float(np.nanmean([r["theta_wire_bits"] for r in rows if r["variant"] == v])) for v in variants}
    out.append("**Bits on the medium per loop and period:** the θ frames take " + ", ".join(
        f"{bits[v]:.0f} ({v})" for v in variants) + f" wire bits; every loop also sends its state, {state_bits} bits "
        "(PLANT_STATE with x[k] as doubles and the 28-byte IP/UDP headers), whatever its controller: "
        + ", ".join(f"{state_bits / (state_bits + bits[v]):.0%} of a {v} loop's bits" for v in variants)
        + ". Where the state frames are most of the traffic, smaller θ packets cannot buy much capacity: a loop "
        "whose θ took no bits at all would put at most " + ", ".join(
            f"{(state_bits + bits[v]) / state_bits:.2f}×" for v in variants) + " as many loops on the same bits.")
    for mix in mixes:
        for l1 in ("l1-float32", "l1-uniform5"):
            if l1 not in variants or "l2" not in variants:
                continue
            wins = [m for m in media if np.mean(c[(mix, l1, m)]) > np.mean(c[(mix, "l2", m)])]
            ties = [m for m in media if np.mean(c[(mix, l1, m)]) == np.mean(c[(mix, "l2", m)])]
            losses = [m for m in media if m not in wins and m not in ties]
            on = lambda ms: "every medium" if len(ms) == len(media) else ", ".join(ms)  # noqa: E731
            parts = [f"{what} on {on(ms)}" for what, ms in (("more loops", wins), ("as many loops", ties),
                                                              ("fewer loops", losses)) if ms]
            out.append(f"**{mix}: {l1} against dense L2:** " + "; ".join(parts) + " (mean capacity over the seeds).")
        alone = {v: float(np.mean([r["rms_alone"] for r in rows if r["mix"] == mix and r["variant"] == v]))
                 for v in variants}
        at = {v: float(np.nanmean([r["max_rms_at_capacity"] for r in rows if r["mix"] == mix and r["variant"] == v]))
              for v in variants}
        out.append(f"**{mix}: what the criterion is relative to:** loop 0 alone on the medium has RMS " + ", ".join(
            f"{alone[v]:.3g} ({v})" for v in variants) + "; the worst loop of a fleet at its capacity, averaged over "
            "media and seeds: " + ", ".join(f"{at[v]:.3g} ({v})" for v in variants) + ". The capacity counts the loops that "
            "keep their own RMS within 10 %, not the loops that track well: read it beside these absolute RMS.")
        best = max(((v, m) for v in variants for m in media), key=lambda vm: np.mean(c[(mix, *vm)]))
        out.append(f"**{mix}: the most loops:** {cell_text(c[(mix, *best)])} with {best[0]} on {best[1]}.")
    return out


def render(rows: Sequence[dict[str, Any]], state_bits: int, command: str) -> str:
    c = cells(rows)
    mixes = sorted({r["mix"] for r in rows}, key=list(MIXES).index)
    media = sorted({r["medium"] for r in rows}, key=list(MEDIA).index)
    variants = sorted({r["variant"] for r in rows}, key=list(VARIANTS).index)
    seeds = sorted({r["seed"] for r in rows})
    periods = sorted({r["periods"] for r in rows})
    lim = max(r["limit"] for r in rows)
    lines = [
        "# How many loops one medium carries", "",
        f"Generated by `{command}` from `fleet.csv` (beside this file; `cosim.studies.capacity`). The capacity is the "
        f"largest number of loops (up to {lim}) at which every loop of the fleet keeps its RMS within "
        f"{TOLERANCE:.0%} of the same loop alone on the same medium of {RATE_BPS:g} bit/s: what sharing costs, not "
        f"what the rate costs. {len(seeds)} seeds (each: its loops' seeds and random phases), "
        f"{', '.join(map(str, periods))} periods per loop on the exact path; mean [min, max] over the seeds.", "",
        "## Findings", ""]
    lines += [f"- {f}" for f in findings(rows, state_bits)]
    for mix in mixes:
        lines += ["", f"## {mix}: {', '.join(MIXES[mix])}", "",
                  "| variant | " + " | ".join(media) + " |", "|" + " --- |" * (len(media) + 1)]
        for v in variants:
            lines.append(f"| {v} | " + " | ".join(cell_text(c[(mix, v, m)]) for m in media) + " |")
    lines += ["", "Media: " + "; ".join(" ".join([m, ", ".join(f"{k} = {v}" for k, v in MEDIA[m].items())]).strip()
                                         for m in media)
              + ". Variants: " + "; ".join(f"{v}: " + (", ".join(f"{k} = {val}" for k, val in VARIANTS[v].items())
                                                       or "the paper's defaults") for v in variants) + ".",
              "", "![capacity per medium](fleet.png)"]
    return "\n".join(lines) + "\n"


def plot(rows: Sequence[dict[str, Any]], path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    c = cells(rows)
    mixes = sorted({r["mix"] for r in rows}, key=list(MIXES).index)
    media = sorted({r["medium"] for r in rows}, key=list(MEDIA).index)
    variants = sorted({r["variant"] for r in rows}, key=list(VARIANTS).index)
    fig, axes = plt.subplots(1, len(mixes), figsize=(6 * len(mixes), 3.8), squeeze=False)
    width = 0.8 / len(variants)
    for ax, mix in zip(axes[0], mixes):
        for j, v in enumerate(variants):
            means = [np.mean(c[(mix, v, m)]) for m in media]
            lo = [means[i] - min(c[(mix, v, m)]) for i, m in enumerate(media)]
            hi = [max(c[(mix, v, m)]) - means[i] for i, m in enumerate(media)]
            ax.bar(np.arange(len(media)) + j * width, means, width, yerr=[lo, hi], capsize=2, label=v)
        ax.set_xticks(np.arange(len(media)) + 0.4 - width / 2, media, rotation=20, fontsize=8)
        ax.set_ylabel(f"loops within {TOLERANCE:.0%} of alone")
        ax.set_title(f"{mix} at {RATE_BPS:g} bit/s", fontsize=10)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_all(rows: Sequence[dict[str, Any]], out, command: str) -> dict[str, Any]:
    from pathlib import Path
    from . import summary_csv
    out = Path(out)
    csv_path = summary_csv.write(rows, COLUMNS, out / "fleet.csv", 10)
    back = summary_csv.read(csv_path, COLUMNS, TEXT, INTEGERS)
    md = out / "fleet.md"
    md.write_text(render(back, state_frame_bits(), command))
    return {"csv": csv_path, "md": md, "png": plot(back, out / "fleet.png")}
