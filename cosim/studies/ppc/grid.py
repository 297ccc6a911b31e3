"""The PPC study's grid (``cosim.studies.ppc``): its cells as ``Task`` s, each one closed-loop run on the
sweep engine's workers (``run_task``), and the CSV row it gives (``COLUMNS``); ``run_study`` runs the grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterable


PERIODS = 101                     # the paper preset's periods
SEEDS = tuple(range(1, 11))
HORIZONS = (1, 2, 4, 8)
METHODS = ("l1", "l2")
L1_ITERATIONS = 50
FEW_ITERATIONS = 10
FEW_ITERATIONS_HORIZONS = (1, 4)
BERNOULLI = (0.0, 0.1, 0.2, 0.3, 0.5)
BURST_LOSS = 0.2
BURSTS = (2.0, 4.0, 8.0)
THRESHOLDS = (0.0, 0.02, 0.05, 0.1, 0.2, 1e9)
TRIGGER_HORIZONS = (1, 4)
TRIGGER_LOSSES = (0.0, 0.2)
FMU_SEEDS = 2
#: the unstable plant's laws: (control.method, control.mu; None: the default μ₂ of L2)
UNSTABLE_LAWS = (("l1", 0.0005), ("l1", 0.002), ("l1", 0.008), ("l2", None))
#: the L2 dropout bounds in the report: H, the most consecutive lost plans D, products up to this length
BOUND_HORIZONS = (1, 2, 4)
BOUND_DROPOUTS = (0, 1, 2, 4, 8)
BOUND_LENGTH = 4
STABILITY_COMMAND = "cosim stability unstable --set plant.model=exact --horizon H --max-dropouts D"
#: RMS within this fraction of the periodic loop's counts as "equal RMS" for the event trigger's findings
EQUAL_RMS = 0.05


@dataclass(frozen=True)
class Task:
    study: str                    # loss | iterations | trigger | fmu | unstable
    method: str                   # l1 | l2
    horizon: int
    iterations: int | None        # ℓ1's FISTA iterations (None for L2)
    loss: float                   # Bernoulli p, or the Gilbert–Elliott chain's mean loss
    burst: float | None           # Gilbert–Elliott mean burst length in datagrams; None: Bernoulli
    threshold: float | None       # event trigger's threshold; None: periodic sending
    seed: int
    plant: str = "exact"
    periods: int = PERIODS
    preset: str = "paper"         # paper | unstable
    mu: float | None = None       # ℓ1's control.mu; None: the preset's default


@dataclass(frozen=True)
class Grid:
    horizons: tuple = HORIZONS
    bernoulli: tuple = BERNOULLI
    bursts: tuple = BURSTS
    burst_loss: float = BURST_LOSS
    few_horizons: tuple = FEW_ITERATIONS_HORIZONS
    trigger_horizons: tuple = TRIGGER_HORIZONS
    thresholds: tuple = THRESHOLDS
    trigger_losses: tuple = TRIGGER_LOSSES
    seeds: tuple = SEEDS
    fmu_seeds: int = FMU_SEEDS
    fmu_count: int = 5
    unstable_laws: tuple = UNSTABLE_LAWS
    unstable_horizons: tuple = HORIZONS
    unstable_losses: tuple = BERNOULLI
    periods: int = PERIODS


#: ``cosim ppc --quick``: two horizons, two Bernoulli losses, one burst length, one unstable cell, two seeds,
#: 20 periods
QUICK = Grid(horizons=(1, 2), bernoulli=(0.0, 0.3), bursts=(4.0,), few_horizons=(2,), trigger_horizons=(2,),
             thresholds=(0.1, 1e9), trigger_losses=(0.0,), seeds=(1, 2), fmu_seeds=1, fmu_count=2,
             unstable_laws=(("l2", None),), unstable_horizons=(2,), unstable_losses=(0.3,), periods=20)


def l1(horizon: int, loss: float, burst: float | None, seed: int, periods: int, study: str = "loss",
       threshold: float | None = None, iterations: int = L1_ITERATIONS) -> Task:
    return Task(study, "l1", horizon, iterations, loss, burst, threshold, seed, periods=periods)


def unstable(method: str, mu: float | None, horizon: int, loss: float, seed: int, periods: int) -> Task:
    return Task("unstable", method, horizon, L1_ITERATIONS if method == "l1" else None, loss, None, None, seed,
                periods=periods, preset="unstable", mu=mu)


def fmu_cells(grid: Grid) -> list[Task]:
    """The spot checks, on the FMU for the first ``fmu_seeds`` seeds: ℓ1 at H = 1 and at the largest H under the
    largest Bernoulli loss, ℓ1 at the largest H under the longest bursts, L2 at H = 2 under the largest loss, and
    the trigger's middle threshold (the first ``fmu_count`` of these)."""
    H, p, b, P = max(grid.horizons), max(grid.bernoulli), max(grid.bursts), grid.periods
    th = grid.thresholds[len(grid.thresholds) // 2]
    out = []
    for s in grid.seeds[:grid.fmu_seeds]:
        cells = [l1(1, p, None, s, P), l1(H, p, None, s, P), l1(H, grid.burst_loss, b, s, P),
                 Task("loss", "l2", min(2, H), None, p, None, None, s, periods=P),
                 l1(max(grid.trigger_horizons), max(grid.trigger_losses), None, s, P, "trigger", th)]
        out += [replace(t, study="fmu", plant="fmu") for t in cells[:grid.fmu_count]]
    return out


def tasks(grid: Grid = Grid()) -> list[Task]:
    P, out = grid.periods, []
    losses = [(p, None) for p in grid.bernoulli] + [(grid.burst_loss, b) for b in grid.bursts]
    for s in grid.seeds:
        for H in grid.horizons:
            for p, b in losses:
                out.append(l1(H, p, b, s, P))
                out.append(Task("loss", "l2", H, None, p, b, None, s, periods=P))
        for H in grid.few_horizons:
            out += [l1(H, p, None, s, P, "iterations", iterations=FEW_ITERATIONS) for p in grid.bernoulli]
        for H in grid.trigger_horizons:
            out += [l1(H, p, None, s, P, "trigger", th) for p in grid.trigger_losses for th in grid.thresholds]
        out += [unstable(m, mu, H, p, s, P) for m, mu in grid.unstable_laws for H in grid.unstable_horizons
                for p in grid.unstable_losses]
    return out + fmu_cells(grid)


def task_of(row: dict[str, Any]) -> Task:
    """The task a CSV row came from."""
    return Task(row["study"], row["method"], row["horizon"], row["iterations"], row["loss"], row["burst"],
                row["threshold"], row["seed"], row["plant"], row["periods"], row["preset"], row["mu"])


def burst_chain(loss: float, burst: float) -> tuple[float, float]:
    """(p_good_to_bad, p_bad_to_good) of a Gilbert–Elliott chain with ``loss_bad`` = 1, no loss in the good
    state, mean loss ``loss`` and mean burst length ``burst`` datagrams."""
    p_bg = 1.0 / burst
    return loss * p_bg / (1.0 - loss), p_bg


def overrides(t: Task) -> dict[str, Any]:
    o: dict[str, Any] = {"plant.model": t.plant, "sim.periods": t.periods, "sim.seed": t.seed,
                         "control.method": t.method, "control.horizon": t.horizon}
    if t.iterations is not None:
        o["control.iterations"] = t.iterations
    if t.mu is not None:
        o["control.mu"] = t.mu
    if t.burst is None:
        o["channel.loss"] = t.loss
    else:
        o.update({"channel.loss": 0.0, "channel.loss_bad": 1.0, "channel.burst": list(burst_chain(t.loss, t.burst))})
    if t.threshold is not None:
        o.update({"channel.trigger": "event", "channel.trigger_threshold": t.threshold})
    return o


def config_of(t: Task):
    from ...config import resolve
    return resolve(t.preset, overrides=overrides(t))


def run_task(t: Task) -> dict[str, Any]:
    """One (cell, seed) → its CSV row; a module-level function, so that the sweep engine's workers can run it.
    One BLAS thread wherever it runs (``cosim.blas``)."""
    from ...blas import single_threaded
    from ...loop import run
    single_threaded()
    res = run(config_of(t), keep="scalars")
    s = res.summary()
    ch = s.get("channel", {})
    frames, link = ch.get("frames", {}), ch.get("link", {})
    n = max(int(s.get("periods_completed", res.periods) or 0), 1)
    state = ch.get("state", {}).get("link", {})
    plan, trig = s.get("plan", {}), s.get("trigger", {})
    sent = int(trig.get("periods_sent", res.periods))
    return {"study": t.study, "preset": t.preset, "method": t.method, "horizon": t.horizon,
            "iterations": t.iterations, "mu": t.mu,
            "channel": "bernoulli" if t.burst is None else "gilbert-elliott", "loss": t.loss, "burst": t.burst,
            "sending": "periodic" if t.threshold is None else "event", "threshold": t.threshold, "plant": t.plant,
            "seed": t.seed, "periods": t.periods, "verdict": res.verdict, "periods_completed": res.periods,
            "rms": float(res.rms) if res.periods else math.nan,
            "payload_bits": float(ch.get("mean_payload_bits", math.nan)),
            "wire_bits": float(ch.get("mean_wire_bits", math.nan)),
            "frame_bytes": float(ch.get("mean_frame_bytes", math.nan)),
            "nonzero_groups": float(ch.get("mean_nonzero_groups", math.nan)),
            "first_applied": first_applied(s),
            "packets_sent": sent, "packets_applied": int(frames.get("periods_by_status", {}).get("applied", 0)),
            "longest_gap": longest_gap(s),
            "datagrams_sent": int(link.get("sent", 0)), "datagrams_lost": int(link.get("lost", 0)),
            "dropout_periods": int(ch.get("dropout_periods", 0)),
            "buffered_periods": int(plan.get("periods_on_buffered_plan", 0)),
            "exhausted_periods": int(plan.get("periods_plan_exhausted", 0)),
            "state_wire_bits": float(state.get("bits_on_wire", 0)) / n}


def first_applied(summary: dict[str, Any]) -> int | None:
    """The first period whose packet the plant applied (None: none was)."""
    status = summary.get("period_columns", {}).get("status", [])
    return next((k for k, st in enumerate(status) if st == "applied"), None)


def longest_gap(summary: dict[str, Any]) -> int | None:
    """The most consecutive periods without a plan applied after the first one applied (a run that diverged: up
    to where it stopped), the D of ``cosim stability --max-dropouts`` the run went through; None: none applied."""
    status = summary.get("period_columns", {}).get("status", [])
    first, longest, gap = first_applied(summary), 0, 0
    if first is None:
        return None
    for st in status[first:]:
        gap = 0 if st == "applied" else gap + 1
        longest = max(longest, gap)
    return longest


COLUMNS = ("study", "preset", "method", "horizon", "iterations", "mu", "channel", "loss", "burst", "sending",
           "threshold", "plant", "seed", "periods", "verdict", "periods_completed", "rms", "payload_bits",
           "wire_bits", "frame_bytes", "nonzero_groups", "first_applied", "packets_sent", "packets_applied",
           "longest_gap", "datagrams_sent", "datagrams_lost", "dropout_periods", "buffered_periods",
           "exhausted_periods", "state_wire_bits")
TEXT = ("study", "preset", "method", "channel", "sending", "plant", "verdict")
INTEGERS = ("horizon", "iterations", "seed", "periods", "periods_completed", "first_applied", "packets_sent",
            "packets_applied", "longest_gap", "datagrams_sent", "datagrams_lost", "dropout_periods",
            "buffered_periods", "exhausted_periods")
#: what a cell is: every column that is not the seed or a measurement (the plant and the periods last)
KEY = ("study", "preset", "method", "horizon", "iterations", "mu", "channel", "loss", "burst", "sending",
       "threshold", "plant", "periods")


def cost(t: Task) -> float:
    """A rough run time, to start the long runs first (ℓ1 plans cost ~H^1.5, the FMU more)."""
    return (t.horizon ** 1.5 * (t.iterations or 2) / 10) * (2 if t.plant == "fmu" else 1)


def run_study(engine=None, quick: bool = False, progress: Callable[[int, int], None] | None = None
              ) -> list[dict[str, Any]]:
    """Every task's row, in ``tasks``' order, on ``engine`` (``cosim.sweep.engine``, made by the command) or
    here; ``quick``: the ``QUICK`` grid (a smoke test of seconds)."""
    todo = tasks(QUICK if quick else Grid())
    order = sorted(range(len(todo)), key=lambda i: -cost(todo[i]))
    rows: list[dict[str, Any] | None] = [None] * len(todo)
    results = (((j, run_task(todo[i])) for j, i in enumerate(order)) if engine is None
               else engine.map(run_task, [todo[i] for i in order]))
    for done, (j, row) in enumerate(results, 1):
        rows[order[j]] = row
        if progress:
            progress(done, len(todo))
    return rows


def key_of(row: dict[str, Any]) -> tuple:
    return tuple(row[k] for k in KEY)


def cells(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(key_of(r), []).append(r)
    return out
