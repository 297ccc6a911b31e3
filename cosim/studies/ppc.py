"""Sparse packetized predictive control under packet loss: the PPC study (``cosim ppc``, docs/ppc.md).

Every cell is the paper's preset on the exact LTI path (``plant.model = exact``), one ordinary closed-loop run
per seed (``sim.seed`` draws the ℓ1 controller's samples and the link's losses), with the plan of
``control.horizon = H`` periods (``cosim.control.ppc``) and the plant playing its buffered plan when a packet
is lost (``channel.dropout = hold`` once the plan has run out).  Three families:

* **loss** — H ∈ ``HORIZONS`` × ℓ1 and dense L2 × the loss models: Bernoulli per datagram at each p of
  ``BERNOULLI``, and Gilbert–Elliott bursts at the mean loss ``BURST_LOSS`` with mean burst lengths
  ``BURSTS`` (datagrams; ``loss_bad`` = 1, no loss in the good state: p_bg = 1/b, p_gb = p̄ p_bg / (1 − p̄));
* **iterations** — ℓ1 at the default ``FEW_ITERATIONS`` FISTA iterations (the paper's 10) on the Bernoulli
  grid, for H ∈ ``FEW_ITERATIONS_HORIZONS``: why the study runs ℓ1 at ``L1_ITERATIONS`` at every H;
* **trigger** — event-triggered sending (``cosim.control.trigger``) for ℓ1 at H ∈ ``TRIGGER_HORIZONS``, each
  threshold of ``THRESHOLDS`` (1e9: send only when the plant's plan has run out), at each loss of
  ``TRIGGER_LOSSES``; its periodic reference is the loss family's cell of the same H and loss;

and **fmu**: a few cells of the other families re-run on the plant FMU (``FMU_CELLS``), the same seeds; and
**unstable**: the case where the plans matter, the ``unstable`` preset (poles +0.1 and −5: hold alone does not keep
it), each law of ``UNSTABLE_LAWS`` (ℓ1 at each μ, ``L1_ITERATIONS`` iterations; L2 at the default μ₂) × H ∈
``HORIZONS`` × Bernoulli p ∈ ``BERNOULLI``, the same seeds: how many runs diverged (verdict ``unstable``: ‖x‖ above
``sim.divergence_bound``, the run stops there) and the RMS of the others, beside the L2 loop's proven dropout bounds
(``cosim.studies.stability.dropouts``, computed when the report is rendered: ``proven``).

One CSV row per (cell, seed), ``run_task`` run on the sweep engine's workers (``cosim.sweep.engine``) or
here; ``render`` writes docs/ppc.md from the rows read back from the CSV (tables and findings, every number
computed from the rows) and ``plot`` the figures.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterable, Sequence

import numpy as np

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
    from ..config import resolve
    return resolve(t.preset, overrides=overrides(t))


def run_task(t: Task) -> dict[str, Any]:
    """One (cell, seed) → its CSV row; a module-level function, so that the sweep engine's workers can run it.
    One BLAS thread wherever it runs (``cosim.blas``)."""
    from ..blas import single_threaded
    from ..loop import run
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


# -- the study on an engine ---------------------------------------------------------------------------------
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


# -- cells and their statistics -----------------------------------------------------------------------------
def key_of(row: dict[str, Any]) -> tuple:
    return tuple(row[k] for k in KEY)


def cells(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(key_of(r), []).append(r)
    return out


class View:
    """The rows by cell, with the grid they span (read from the rows, so a quick study renders too)."""

    def __init__(self, rows: Sequence[dict[str, Any]]):
        self.rows, self.cells = list(rows), cells(rows)
        loss = [r for r in rows if r["study"] == "loss"]
        self.horizons = sorted({r["horizon"] for r in loss})
        self.methods = [m for m in METHODS if any(r["method"] == m for r in loss)]
        self.columns = sorted({(r["burst"] is not None, r["burst"] or 0.0, r["loss"]) for r in loss})
        self.columns = [(c[2], c[1] if c[0] else None) for c in self.columns]      # (loss, burst), Bernoulli first
        self.bernoulli = [p for p, b in self.columns if b is None]
        self.bursts = [b for p, b in self.columns if b is not None]
        self.seeds = sorted({r["seed"] for r in rows if r["plant"] == "exact"})
        self.periods = sorted({r["periods"] for r in rows})[0]
        trig = [r for r in rows if r["study"] == "trigger"]
        self.trigger_horizons = sorted({r["horizon"] for r in trig})
        self.trigger_losses = sorted({r["loss"] for r in trig})
        self.thresholds = sorted({r["threshold"] for r in trig})
        self.few = sorted({r["horizon"] for r in rows if r["study"] == "iterations"})
        uns = [r for r in rows if r["study"] == "unstable"]
        self.laws = sorted({(r["method"], r["mu"]) for r in uns}, key=lambda law: (law[0], law[1] or 0.0))
        self.unstable_horizons = sorted({r["horizon"] for r in uns})
        self.unstable_losses = sorted({r["loss"] for r in uns})
        self.unstable_seeds = sorted({r["seed"] for r in uns})

    def get(self, study: str, method: str, horizon: int, loss: float, burst: float | None = None,
            threshold: float | None = None, iterations: int | None = None, plant: str = "exact",
            preset: str = "paper", mu: float | None = None) -> list[dict]:
        if method == "l1" and iterations is None:
            iterations = L1_ITERATIONS
        channel = "bernoulli" if burst is None else "gilbert-elliott"
        sending = "periodic" if threshold is None else "event"
        return self.cells.get((study, preset, method, horizon, iterations if method == "l1" else None, mu, channel,
                               loss, burst, sending, threshold, plant, self.periods), [])

    def unstable(self, law: tuple[str, float | None], horizon: int, loss: float) -> list[dict]:
        """The unstable plant's cell of ``law`` = (method, μ)."""
        return self.get("unstable", law[0], horizon, loss, preset="unstable", mu=law[1])

    def loss_cell(self, method, horizon, loss, burst=None, iterations=None) -> list[dict]:
        return self.get("iterations" if iterations == FEW_ITERATIONS else "loss", method, horizon, loss, burst,
                        iterations=iterations)


def values(cell: Sequence[dict], col: str) -> np.ndarray:
    return np.array([r[col] for r in cell], dtype=float)


def mean(cell: Sequence[dict], col: str) -> float:
    v = values(cell, col)
    return float(np.mean(v)) if v.size else math.nan


def applied_share(cell: Sequence[dict]) -> float:
    """The share of the packets sent that the plant applied, over the seeds."""
    sent = sum(r["packets_sent"] for r in cell)
    return sum(r["packets_applied"] for r in cell) / sent if sent else math.nan


def rms_text(cell: Sequence[dict]) -> str:
    v = values(cell, "rms")
    if not v.size:
        return "–"
    flag = "" if all(r["verdict"] in ("ok", "poor") for r in cell) else "†"
    return f"{np.mean(v):.4g} [{np.min(v):.4g}, {np.max(v):.4g}]{flag}"


def bits_text(cell: Sequence[dict], col: str = "payload_bits") -> str:
    v = values(cell, col)
    return f"{np.mean(v):.0f} [{np.min(v):.0f}, {np.max(v):.0f}]" if v.size else "–"


def pct(x: float) -> str:
    return f"{x:+.0%}".replace("-", "−")


def loss_label(loss: float, burst: float | None) -> str:
    return f"p = {loss:g}" if burst is None else f"bursts of {burst:g} (p̄ = {loss:g})"


def seeds_better(a: Sequence[dict], b: Sequence[dict]) -> int:
    """In how many seeds cell ``a``'s RMS is below cell ``b``'s (paired by seed)."""
    rb = {r["seed"]: r["rms"] for r in b}
    return sum(1 for r in a if r["seed"] in rb and r["rms"] < rb[r["seed"]])


# -- findings -----------------------------------------------------------------------------------------------
def finding_where_ppc_helps(v: View) -> list[str]:
    if "l1" not in v.methods or 1 not in v.horizons or len(v.horizons) < 2 or 0.0 not in v.bernoulli:
        return []
    parts = []
    for p, b in v.columns:
        base = v.loss_cell("l1", 1, p, b)
        best = min(v.horizons, key=lambda H: mean(v.loss_cell("l1", H, p, b), "rms"))
        m1, mb = mean(base, "rms"), mean(v.loss_cell("l1", best, p, b), "rms")
        parts.append(f"{loss_label(p, b)}: H = 1 itself ({m1:.4g})" if best == 1 else
                     f"{loss_label(p, b)}: H = {best}, {mb:.4g} against {m1:.4g} ({pct(mb / m1 - 1)}, lower in "
                     f"{seeds_better(v.loss_cell('l1', best, p, b), base)} of {len(base)} seeds)")
    hi, rest = max(v.bernoulli), v.horizons[1:]
    at0 = {H: mean(v.loss_cell("l1", H, 0.0), "rms") for H in v.horizons}
    pen = {H: mean(v.loss_cell("l1", H, hi), "rms") / at0[H] for H in v.horizons}
    lower = [H for H in rest if pen[H] < (1 - EQUAL_RMS) * pen[1]]
    return ["**Where ℓ1 PPC helps:** the horizon with the lowest mean RMS at each loss model, against H = 1 at the "
            "same loss — " + "; ".join(parts) + ". Most of that is there without loss: at p = 0 the mean RMS of "
            + ", ".join(f"H = {H} is {pct(at0[H] / at0[1] - 1)}" for H in rest) + " against H = 1's (the prediction "
            f"over the horizon, not the buffered entries), and the loss penalty, mean RMS at p = {hi:g} over the same "
            "H's at p = 0, is " + ", ".join(f"×{pen[H]:.2f} (H = {H})" for H in v.horizons) + ": "
            + (f"H = {', '.join(map(str, lower))} lowers it by more than {EQUAL_RMS:.0%}." if lower else
               f"no horizon lowers it by more than {EQUAL_RMS:.0%} against H = 1 with hold.")]


def late(cell: Sequence[dict]) -> list[dict]:
    """The runs whose first packet the plant applied came after period 0 (or never came)."""
    return [r for r in cell if r["first_applied"] != 0]


def on_time(cell: Sequence[dict]) -> list[dict]:
    return [r for r in cell if r["first_applied"] == 0]


def finding_startup(v: View) -> list[str]:
    lossy = [p for p in v.bernoulli if p > 0]
    if "l1" not in v.methods or not lossy or 0.0 not in v.bernoulli:
        return []
    runs = {H: [r for p in lossy for r in v.loss_cell("l1", H, p)] for H in v.horizons}
    every = [r for H in v.horizons for r in runs[H]]
    bad, good = late(every), on_time(every)
    hi = max(v.bernoulli)
    steady = {H: (mean(v.loss_cell("l1", H, 0.0), "rms"), mean(on_time(v.loss_cell("l1", H, hi)), "rms"))
              for H in v.horizons}
    bursts = [r for b in v.bursts for H in v.horizons for r in v.loss_cell("l1", H, v.columns[-1][0], b)]
    out = (f"**What loss costs the ℓ1 loop is mostly its start:** the first periods' θ are dense (the loop starts "
           f"from rest), and of the {len(every)} ℓ1 runs under Bernoulli loss "
           f"(p = {', '.join(f'{p:g}' for p in lossy)}"
           f"), {len(bad)} had no packet applied in period 0 (" + ", ".join(
               f"{len(late(runs[H]))} at H = {H}" for H in v.horizons)
           + f"): their mean RMS is {mean(bad, 'rms'):.4g}, "
           f"the others' {mean(good, 'rms'):.4g}. Over the runs whose period-0 packet arrived, the mean RMS from "
           f"p = 0 to p = {hi:g} goes " + ", ".join(f"{a:.4g} → {b:.4g} (H = {H})" for H, (a, b) in steady.items())
           + (": once started, the loop rides out lost packets with hold or with a plan alike "
              f"(within {EQUAL_RMS:.0%})."
              if all(b <= (1 + EQUAL_RMS) * a for a, b in steady.values()) else "."))
    if bursts:
        out += (f" The Gilbert–Elliott chain starts in its good state: {len(late(bursts))} of its {len(bursts)} ℓ1 "
                "runs lost their first packet.")
    return [out]


def finding_bits(v: View) -> list[str]:
    if "l1" not in v.methods or 0.0 not in v.bernoulli:
        return []
    pay = {H: mean(v.loss_cell("l1", H, 0.0), "payload_bits") for H in v.horizons}
    wire = {H: mean(v.loss_cell("l1", H, 0.0), "wire_bits") for H in v.horizons}
    entry = {H: mean(v.loss_cell("l1", H, 0.0), "nonzero_groups") / H for H in v.horizons}
    h1, top = v.horizons[0], max(v.horizons)
    alike = all(abs(entry[H] / entry[h1] - 1) <= 0.15 for H in v.horizons)
    return ["**What the horizon costs in bits (ℓ1, p = 0):** payload per period " + ", ".join(
        f"{pay[H]:.0f} (H = {H}" + (f", ×{pay[H] / pay[h1]:.2f}" if H != h1 else "") + ")" for H in v.horizons)
        + "; on the wire, with the MAVLink and IP/UDP headers, " + ", ".join(
        f"{wire[H]:.0f}" + (f" (×{wire[H] / wire[h1]:.2f})" if H != h1 else "") for H in v.horizons)
        + ". Nonzero groups per plan entry: " + ", ".join(f"{entry[H]:.2f}" for H in v.horizons) + ": "
        + ("a plan's later entries are about as sparse as its first (within 15 %), so the payload grows about in "
           "proportion to H" if alike else f"a plan's entries are not as sparse as one period's vector, "
           f"{entry[top] / entry[h1]:.2f}× its groups per entry at H = {top}")
        + f"; the headers, paid once per packet, make the wire cost grow ×{wire[top] / wire[h1]:.2f} where the "
        f"payload grows ×{pay[top] / pay[h1]:.2f}."]


def finding_sparsity_claim(v: View) -> list[str]:
    if v.methods != list(METHODS) or 0.0 not in v.bernoulli:
        return []
    pay = {(m, H): mean(v.loss_cell(m, H, 0.0), "payload_bits") for m in METHODS for H in v.horizons}
    dg = {(m, H): mean(v.loss_cell(m, H, 0.0), "datagrams_sent") / v.periods for m in METHODS for H in v.horizons}
    top, h1 = max(v.horizons), v.horizons[0]
    ratio = [pay[("l2", H)] / pay[("l1", H)] for H in v.horizons]
    grow1, grow2 = pay[("l1", top)] / pay[("l1", h1)], pay[("l2", top)] / pay[("l2", h1)]
    smaller = pay[("l1", top)] < pay[("l2", h1)]
    return ["**The sparse-PPC claim (Nagahara, Quevedo & Østergaard, IEEE TAC 2014: sparse plans make small "
            "packets):** at p = 0 the dense L2 plan is " + ", ".join(f"{x:.0f}×" for x in ratio)
            + " the ℓ1 plan's payload at H = " + ", ".join(map(str, v.horizons))
            + f"; the ℓ1 plan of H = {top} ({pay[('l1', top)]:.0f} bits) is "
            + ("smaller" if smaller else "not smaller") + f" than one dense L2 vector ({pay[('l2', h1)]:.0f} bits), "
            f"and takes {dg[('l1', top)]:.3g} datagrams per period against the dense plan's {dg[('l2', top)]:.3g}. "
            + ("So the claim holds as a ratio — sparsity keeps a plan at most "
               f"1/{min(ratio):.0f} of the dense one at "
               "every H — " if min(ratio) > 1 else "So sparsity does not keep the plans smaller here, ")
            + f"but a long plan is not free: from H = {h1} to {top} the ℓ1 plan grows ×{grow1:.2f}, the dense one "
            f"×{grow2:.2f}."]


def finding_l2(v: View) -> list[str]:
    if v.methods != list(METHODS) or len(v.horizons) < 2 or 0.0 not in v.bernoulli:
        return []
    hi, top = max(v.bernoulli), max(v.horizons)
    per = {H: mean(v.loss_cell("l2", H, 0.0), "datagrams_sent") / v.periods for H in v.horizons}
    share = {H: applied_share(v.loss_cell("l2", H, hi)) for H in v.horizons}
    best2 = min(v.horizons[1:], key=lambda H: mean(v.loss_cell("l2", H, 0.0), "rms"))
    best1 = min(v.horizons, key=lambda H: mean(v.loss_cell("l1", H, 0.0), "rms"))
    m2, m1 = mean(v.loss_cell("l2", best2, 0.0), "rms"), mean(v.loss_cell("l1", best1, 0.0), "rms")
    bits = mean(v.loss_cell("l2", best2, 0.0), "payload_bits") / mean(v.loss_cell("l1", best1, 0.0), "payload_bits")
    return ["**Dense L2 PPC:** at p = 0 the L2 loop's mean RMS goes " + ", ".join(
        f"{mean(v.loss_cell('l2', H, 0.0), 'rms'):.4g} (H = {H})" for H in v.horizons)
        + f": with a plan, L2's best ({m2:.4g}, H = {best2}) is " + ("below" if m2 < m1 else "not below")
        + f" ℓ1's best ({m1:.4g}, H = {best1}), at {bits:.0f}× its payload. Its plan is "
        + ", ".join(f"{per[H]:.3g}" for H in v.horizons) + " datagrams, and loss is per "
        f"datagram: at p = {hi:g} the plant applies " + ", ".join(f"{share[H]:.0%}" for H in v.horizons)
        + " of the plans sent ((1 − p)^datagrams: " + ", ".join(
            f"{(1 - hi) ** per[H]:.0%}" for H in v.horizons) + "), and the mean RMS is " + ", ".join(
            f"{mean(v.loss_cell('l2', H, hi), 'rms'):.4g}" for H in v.horizons)
        + f": a dense plan long enough to cover losses is too long to get through them, and at p = {hi:g} the "
        f"H = {top} dense loop does " + ("worse" if mean(v.loss_cell("l2", top, hi), "rms")
                                          > mean(v.loss_cell("l2", 1, hi), "rms") else "better")
        + " than the dense loop without a plan."]


def finding_bursts(v: View) -> list[str]:
    if "l1" not in v.methods or not v.bursts or len(v.horizons) < 2:
        return []
    p = v.columns[-1][0]
    cols = ([(p, None)] if p in v.bernoulli else []) + [(p, b) for b in v.bursts]
    spread = max(float(np.ptp([mean(v.loss_cell("l1", H, p, b), "rms") for b in v.bursts])
                       / mean(v.loss_cell("l1", H, p, v.bursts[0]), "rms")) for H in v.horizons)
    return [f"**Bursts at the same mean loss {p:g} (ℓ1):** mean RMS " + "; ".join(
        f"{loss_label(q, b)}: " + ", ".join(f"{mean(v.loss_cell('l1', H, q, b), 'rms'):.4g}" for H in v.horizons)
        for q, b in cols) + f" (H = {', '.join(map(str, v.horizons))}); the share of periods that ran out of plan "
        "and fell back on hold: " + "; ".join(
        f"{loss_label(q, b)}: " + ", ".join(
            f"{mean(v.loss_cell('l1', H, q, b), 'exhausted_periods') / v.periods:.0%}" for H in v.horizons[1:])
        for q, b in cols) + f" (H = {', '.join(map(str, v.horizons[1:]))})" + (
            f". Across the burst lengths the mean RMS moves by at most {spread:.0%} at any H." if len(v.bursts) > 1
            else ".")]


def finding_iterations(v: View) -> list[str]:
    hi, parts, grows = max(v.bernoulli), [], []
    for H in v.few:
        few, full = v.loss_cell("l1", H, 0.0, iterations=FEW_ITERATIONS), v.loss_cell("l1", H, 0.0)
        if not few or not full:
            continue
        grows.append((H, mean(few, "payload_bits") / mean(full, "payload_bits")))
        parts.append(f"H = {H}: mean RMS {mean(few, 'rms'):.4g} at {mean(few, 'payload_bits'):.0f} payload bits per "
                     f"period against {mean(full, 'rms'):.4g} at {mean(full, 'payload_bits'):.0f} (p = 0), "
                     f"{mean(v.loss_cell('l1', H, hi, iterations=FEW_ITERATIONS), 'rms'):.4g} against "
                     f"{mean(v.loss_cell('l1', H, hi), 'rms'):.4g} (p = {hi:g})")
    if not parts:
        return []
    H, g = max(grows)
    return [f"**ℓ1 with the paper's {FEW_ITERATIONS} FISTA iterations against {L1_ITERATIONS}:** " + "; ".join(parts)
            + f". Stopped after {FEW_ITERATIONS} iterations the H = {H} plan is {g:.1f}× as many bits: a plan is a "
            "larger problem than one period's and FISTA has not made it sparse yet. So every ℓ1 cell here runs "
            f"{L1_ITERATIONS} iterations, H = 1 included" + (
                f" (which makes this study's H = 1 loop better than the paper's at its default {FEW_ITERATIONS})"
                if 1 in v.few and mean(v.loss_cell("l1", 1, 0.0), "rms")
                < mean(v.loss_cell("l1", 1, 0.0, iterations=FEW_ITERATIONS), "rms") else "") + "." if g > 1.5 else
            f"**ℓ1 with the paper's {FEW_ITERATIONS} FISTA iterations against {L1_ITERATIONS}:** " + "; ".join(parts)
            + "."]


def finding_trigger(v: View) -> list[str]:
    out = []
    for H in v.trigger_horizons:
        for p in v.trigger_losses:
            per = v.loss_cell("l1", H, p)
            if not per:
                continue
            m, bits = mean(per, "rms"), mean(per, "payload_bits")
            ev = {th: v.get("trigger", "l1", H, p, threshold=th) for th in v.thresholds}
            ok = [th for th in v.thresholds if mean(ev[th], "rms") <= (1 + EQUAL_RMS) * m]
            head = (f"**Event trigger, H = {H}, p = {p:g}:** periodic sending has mean RMS {m:.4g} at {bits:.0f} "
                    "payload bits per period; ")
            if ok:
                th = min(ok, key=lambda t: mean(ev[t], "payload_bits"))
                e = ev[th]
                out.append(head + f"threshold {th:g} keeps it within {EQUAL_RMS:.0%} ({mean(e, 'rms'):.4g}) at "
                           f"{mean(e, 'payload_bits'):.0f} bits, {1 - mean(e, 'payload_bits') / bits:.0%} fewer, "
                           f"sending in {mean(e, 'packets_sent'):.1f} of {v.periods} periods.")
            else:
                th = min(v.thresholds, key=lambda t: mean(ev[t], "rms"))
                out.append(head + f"no threshold keeps it within {EQUAL_RMS:.0%}; the best, {th:g}, has "
                           f"{mean(ev[th], 'rms'):.4g} at {mean(ev[th], 'payload_bits'):.0f} bits.")
            top = max(v.thresholds)
            out[-1] += (f" Threshold {top:g}" + (" (sending only when the plan runs out)" if H > 1 else "")
                        + f": {mean(ev[top], 'rms'):.4g} at {mean(ev[top], 'payload_bits'):.0f} bits.")
            same = top
            for t in sorted(v.thresholds, reverse=True):        # the thresholds that send as the largest does
                if mean(ev[t], "packets_sent") != mean(ev[top], "packets_sent"):
                    break
                same = t
            if H > 1 and same < top:
                out[-1] += f" From threshold {same:g} on it sends as that one does."
    for p in v.trigger_losses:
        periodic = [(H, v.loss_cell("l1", H, p)) for H in v.horizons if v.loss_cell("l1", H, p)]
        if not periodic or not out:
            continue
        H0, c0 = min(periodic, key=lambda hc: mean(hc[1], "rms"))
        anyway = periodic + [((H, th), v.get("trigger", "l1", H, p, threshold=th))
                             for H in v.trigger_horizons for th in v.thresholds]
        fit = [(k, c) for k, c in anyway if mean(c, "rms") <= (1 + EQUAL_RMS) * mean(c0, "rms")]
        k, c = min(fit, key=lambda kc: mean(kc[1], "payload_bits"))
        what = f"periodic H = {k}" if isinstance(k, int) else f"the event trigger at H = {k[0]}, threshold {k[1]:g}"
        out.append(f"**The fewest bits at the best periodic RMS, p = {p:g}:** the best periodic ℓ1 loop is H = {H0} "
                   f"({mean(c0, 'rms'):.4g} at {mean(c0, 'payload_bits'):.0f} payload bits per period); the cheapest "
                   f"ℓ1 cell within {EQUAL_RMS:.0%} of its RMS is {what} ({mean(c, 'rms'):.4g} at "
                   f"{mean(c, 'payload_bits'):.0f} bits, {mean(c, 'payload_bits') / mean(c0, 'payload_bits'):.0%} of "
                   "them).")
    if out:
        extra = [mean(v.get("trigger", "l1", H, p, threshold=min(v.thresholds)), "state_wire_bits")
                 - mean(v.loss_cell("l1", H, p), "state_wire_bits") for H in v.trigger_horizons
                 for p in v.trigger_losses[:1]]
        out.append("The trigger reads the plant's plan from an extension field of its state frames: those cost "
                   + ", ".join(f"{x:.0f}" for x in extra) + " wire bits per period more than the periodic loop's "
                   f"(H = {', '.join(map(str, v.trigger_horizons))}, p = {v.trigger_losses[0]:g}), on the sensor's "
                   "link.")
    return out


def fmu_pairs(v: View) -> list[tuple[dict, dict]]:
    """(FMU row, its exact twin: the same cell of another family, the same seed) for every FMU row."""
    exact = {(key_of(r)[1:-2], r["seed"]): r for r in v.rows if r["plant"] == "exact"}
    return [(r, exact[(key_of(r)[1:-2], r["seed"])]) for r in v.rows
            if r["plant"] == "fmu" and (key_of(r)[1:-2], r["seed"]) in exact]


def finding_fmu(v: View) -> list[str]:
    pairs = fmu_pairs(v)
    if not pairs:
        return []
    d = max(abs(f["rms"] / e["rms"] - 1) for f, e in pairs)
    same = all(f["payload_bits"] == e["payload_bits"] for f, e in pairs)
    return [f"**The FMU path:** {len(pairs)} runs re-run on the plant FMU " + (
        "give the exact path's RMS to the CSV's 10 digits" if d == 0 else
        f"differ from the exact path by at most {d:.1g} in relative RMS")
        + (", with the same payload bits" if same else "") + ": the exact path stands for the FMU here."]


# -- the unstable plant -------------------------------------------------------------------------------------
def bounded(cell: Sequence[dict]) -> list[dict]:
    """The runs that did not diverge (within the periods run)."""
    return [r for r in cell if r["verdict"] in ("ok", "poor")]


def diverged(cell: Sequence[dict]) -> list[dict]:
    """The runs whose state diverged (verdict ``unstable``: ‖x‖ above ``sim.divergence_bound``; the run stopped)."""
    return [r for r in cell if r["verdict"] == "unstable"]


def at_rest(cell: Sequence[dict]) -> list[dict]:
    """The bounded runs whose plant applied no plan: it stayed at x = 0, bounded because nothing moved it."""
    return [r for r in bounded(cell) if r["packets_applied"] == 0]


def held(cell: Sequence[dict]) -> int:
    """How many runs applied a plan and stayed bounded."""
    return len(bounded(cell)) - len(at_rest(cell))


def diverged_text(cell: Sequence[dict]) -> str:
    rest = len(at_rest(cell))
    return f"{len(diverged(cell))}" + (f" ({rest} at rest)" if rest else "") if cell else "–"


@functools.lru_cache(maxsize=None)
def unstable_defaults() -> tuple[float, float]:
    """(the L2 law's μ₂, ``sim.divergence_bound``) of the ``unstable`` preset."""
    from ..config import resolve
    cfg = resolve("unstable")
    return cfg["control.mu2"], cfg["sim.divergence_bound"]


def law_label(law: tuple[str, float | None]) -> str:
    return f"ℓ1 μ = {law[1]:g}" if law[0] == "l1" else f"L2 μ₂ = {unstable_defaults()[0]:g}"


@functools.lru_cache(maxsize=None)
def proven(horizon: int, dropouts: int):
    """The L2 loop's dropout bounds on the unstable plant (``cosim.studies.stability.dropouts.Bounds``), as
    ``STABILITY_COMMAND`` computes them, over the products up to length ``BOUND_LENGTH``."""
    from ..config import resolve
    from .stability.dropouts import bounds, interval_maps
    cfg = resolve("unstable", overrides={"plant.model": "exact", "control.method": "l2", "control.horizon": horizon})
    return bounds(interval_maps(cfg, dropouts), max_length=BOUND_LENGTH)


def bound_horizons(v: View) -> list[int]:
    return [H for H in BOUND_HORIZONS if H in v.unstable_horizons] if ("l2", None) in v.laws else []


def stable_up_to(horizon: int) -> int | None:
    """The largest D of ``BOUND_DROPOUTS`` up to which every D is proven stable (None: not even the first)."""
    out = None
    for D in BOUND_DROPOUTS:
        if proven(horizon, D).verdict != "proven stable":
            break
        out = D
    return out


def bounds_text(horizon: int) -> str:
    verdicts = {D: proven(horizon, D).verdict for D in BOUND_DROPOUTS}
    up = stable_up_to(horizon)
    bad = [D for D, x in verdicts.items() if x == "proven unstable"]
    open_ = [D for D, x in verdicts.items() if x == "not proven"]
    return (f"H = {horizon}: " + ("proven stable for no D" if up is None else
                                  "proven stable without loss (D = 0) only" if up == 0 else
                                  f"proven stable up to D = {up}")
            + (f", proven unstable from D = {bad[0]}" if bad else "")
            + (f", not proven at D = {', '.join(map(str, open_))}" if open_ else ""))


def finding_unstable(v: View) -> list[str]:
    lossy = [p for p in v.unstable_losses if p > 0]
    if not v.laws or not lossy:
        return []
    n, hs, h1 = len(v.unstable_seeds), v.unstable_horizons, v.unstable_horizons[0]
    parts = []
    for law in v.laws:
        cell = functools.partial(v.unstable, law)
        gain = {(p, H): held(cell(H, p)) - held(cell(h1, p)) for p in lossy for H in hs[1:]}
        total = (f" (over p = {', '.join(f'{p:g}' for p in lossy)}: " + ", ".join(
            f"{sum(len(diverged(cell(H, p))) for p in lossy)} (H = {H})" for H in hs) + f" of {len(lossy) * n} "
            "runs diverged)")
        if not gain:
            parts.append(f"{law_label(law)}: H = {h1} diverged in " + ", ".join(
                f"{diverged_text(cell(h1, p))} of {n} (p = {p:g})" for p in lossy))
        elif max(gain.values()) > 0:
            p, best = max(gain, key=gain.get)
            parts.append(f"{law_label(law)}: at p = {p:g}, H = {h1} diverged in {len(diverged(cell(h1, p)))} of {n} "
                         "seeds, " + ", ".join(f"H = {H} in {diverged_text(cell(H, p))}" for H in hs[1:])
                         + f"; the bounded runs' mean RMS at H = {best} is {mean(bounded(cell(best, p)), 'rms'):.4g}"
                         + (f" against {mean(cell(best, 0.0), 'rms'):.4g} at p = 0" if cell(best, 0.0) else "")
                         + total)
        else:
            parts.append(f"{law_label(law)}: no horizon kept more runs bounded with a plan applied than H = {h1} at "
                         f"any loss; at p = {lossy[-1]:g} H = {h1} diverged in {len(diverged(cell(h1, lossy[-1])))} "
                         f"of {n}, " + ", ".join(f"H = {H} in {diverged_text(cell(H, lossy[-1]))}" for H in hs[1:])
                         + total)
    out = [f"**The unstable plant, where the plans matter** (poles +0.1 and −5; diverged: ‖x‖ above "
           f"{unstable_defaults()[1]:g}, the run stopped; at rest: the plant applied no plan and never left x = 0): "
           + "; ".join(parts) + ". Bounded is not tracking: see the bounded runs' RMS below."]
    l1s = [law for law in v.laws if law[0] == "l1"]
    if l1s and ("l2", None) in v.laws and 0.0 in v.unstable_losses:
        dense = {H: mean(v.unstable(("l2", None), H, 0.0), "payload_bits") for H in hs}
        ratio = {(law, H): mean(v.unstable(law, H, 0.0), "payload_bits") / dense[H] for law in l1s for H in hs}
        rest = [r for law in v.laws for H in hs for p in v.unstable_losses for r in at_rest(v.unstable(law, H, p))]
        text = (f"**ℓ1 on the unstable plant at {L1_ITERATIONS} FISTA iterations:** at p = 0 its mean RMS is "
                + "; ".join(f"μ = {law[1]:g}: " + ", ".join(f"{mean(v.unstable(law, H, 0.0), 'rms'):.4g}" for H in hs)
                            for law in l1s) + f" (H = {', '.join(map(str, hs))}), L2's " + ", ".join(
                    f"{mean(v.unstable(('l2', None), H, 0.0), 'rms'):.4g}" for H in hs)
                + "; its payload per period over the dense L2 plan's is "
                + "; ".join(f"μ = {law[1]:g}: " + ", ".join(f"{ratio[(law, H)]:.2f}" for H in hs) for law in l1s)
                + ".")
        if len(hs) > 1:
            low = min(ratio[(law, H)] for law in l1s for H in hs[1:])
            text += (f" At H ≥ {hs[1]} every ℓ1 plan is at least {low:.0%} of the dense plan's bits: FISTA has not "
                     f"made it sparse in {L1_ITERATIONS} iterations, and it fragments into about as many datagrams."
                     if low >= 0.5 else "")
            if rest:
                still = all(mean(v.unstable(law, H, 0.0), "rms") >= (1 - EQUAL_RMS) * mean(rest, "rms")
                            for law in l1s for H in hs[1:])
                text += (f" A run at rest has RMS {mean(rest, 'rms'):.4g} (the reference's own)"
                         + (f": without loss the ℓ1 plans of H ≥ {hs[1]} track within {EQUAL_RMS:.0%} of that, no "
                            "better than the plant at rest." if still else "."))
        out.append(text)
    hb = bound_horizons(v)
    if hb:
        l2 = functools.partial(v.unstable, ("l2", None))
        p, q0 = lossy[len(lossy) // 2], v.unstable_losses[0]
        per = {H: mean(l2(H, q0), "datagrams_sent") / mean(l2(H, q0), "packets_sent") for H in hb}
        groups = []
        for H in hb:
            D = stable_up_to(H)
            runs = [r for q in v.unstable_losses for r in l2(H, q) if r["longest_gap"] is not None]
            within = [D is not None and r["longest_gap"] <= D for r in runs]
            groups.append((H, D, [r for r, w in zip(runs, within) if w], [r for r, w in zip(runs, within) if not w]))
        text = (f"**The L2 runs against the proven bounds:** `{STABILITY_COMMAND}` bounds the L2 loop's joint spectral "
                "radius over every pattern of at most D consecutive lost plans (the table below, products up to "
                f"length {BOUND_LENGTH}): " + "; ".join(bounds_text(H) for H in hb) + ". Those are lost plans; here "
                "loss is per datagram and the L2 plan is " + ", ".join(f"{per[H]:.3g}" for H in hb)
                + f" datagrams (H = {', '.join(map(str, hb))}), so at p = {p:g} the plant applied "
                + ", ".join(f"{applied_share(l2(H, p)):.0%}" for H in hb) + " of the plans sent. By each run's longest "
                "gap after its first plan (`longest_gap`: the most consecutive periods without a plan applied), over "
                "every loss: " + "; ".join(
                    f"H = {H}: " + (f"{len(diverged(ins))} of the {len(ins)} runs whose gaps stayed within the proven "
                                    f"D = {D} diverged, " if D is not None else "")
                    + f"{len(diverged(outs))} of the {len(outs)} with longer gaps" for H, D, ins, outs in groups)
                + ".")
        if any(ins for _, _, ins, _ in groups):
            text += (" No run within its proven bound diverged." if not any(diverged(ins) for _, _, ins, _ in groups)
                     else " Some runs within their proven bound diverged: the bounds and the runs disagree.")
        out.append(text)
    return out


def findings(rows: Sequence[dict[str, Any]]) -> list[str]:
    v = View(rows)
    return [*finding_where_ppc_helps(v), *finding_startup(v), *finding_bits(v), *finding_sparsity_claim(v),
            *finding_l2(v), *finding_bursts(v), *finding_iterations(v), *finding_trigger(v), *finding_fmu(v),
            *finding_unstable(v)]


# -- the report ---------------------------------------------------------------------------------------------
def table(head: Sequence[str], body: Iterable[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head), *("| " + " | ".join(r) + " |" for r in body)]


def render(rows: Sequence[dict[str, Any]], command: str) -> str:
    v = View(rows)
    col_heads = [loss_label(p, b) for p, b in v.columns]
    chains = "; ".join(f"b = {b:g}: p_gb = {burst_chain(p, b)[0]:.4g}, p_bg = {burst_chain(p, b)[1]:.4g}"
                       for p, b in v.columns if b is not None)
    lines = [
        "# Sparse packetized predictive control under packet loss", "",
        f"Generated by `{command}` from `ppc.csv` (beside this file; `cosim.studies.ppc`). Every cell is the paper's "
        "preset on the exact path (the FMU spot checks and the unstable plant's section excepted), "
        f"{v.periods} periods, {len(v.seeds)} seeds "
        "(`sim.seed`: the ℓ1 samples and the link's losses); mean [min, max] over the seeds. Each period the "
        "controller sends one plan of H periods "
        "(`control.horizon`; H = 1 is the paper's loop) as one packet, which the plant buffers and plays on when "
        "the next packets are lost; `channel.dropout = hold` plays only when the plan has run out. ℓ1 runs "
        f"{L1_ITERATIONS} FISTA iterations at every H (`control.iterations`; the default {FEW_ITERATIONS} leaves a "
        "plan unconverged: see its table); L2 is the dense plan. Loss is per datagram: Bernoulli with "
        "probability p, or Gilbert–Elliott bursts (`channel.burst`, `loss_bad` = 1, no loss in the good state) of "
        f"mean length b datagrams at the mean loss p̄ ({chains}). A plan split into several datagrams is lost "
        "when any of them is. Payload bits are the packet's codec bits, wire bits add the MAVLink and IP/UDP "
        "headers, both per period (a period that sends nothing counts 0). † marks a cell with a run that did "
        "not complete.", "", "## Findings", ""]
    lines += [f"- {f}" for f in findings(rows)]
    for m, name in (("l1", f"ℓ1 PPC ({L1_ITERATIONS} iterations)"), ("l2", "dense L2 PPC")):
        if m not in v.methods:
            continue
        lines += ["", f"## RMS error: {name}", ""]
        lines += table(["H", *col_heads], ([str(H), *(rms_text(v.loss_cell(m, H, p, b)) for p, b in v.columns)]
                                           for H in v.horizons))
    lines += ["", "## Plans the plant applied (share of the packets sent, over the seeds)", ""]
    lines += table(["method", "H", *col_heads], ([m, str(H), *(f"{applied_share(v.loss_cell(m, H, p, b)):.1%}"
                                                              for p, b in v.columns)]
                                                 for m in v.methods for H in v.horizons))
    lossless = 0.0 if 0.0 in v.bernoulli else v.columns[0][0]
    lines += ["", f"## Bits per period (p = {lossless:g})", ""]
    lines += table(["method", "H", "payload bits", "wire bits", "datagrams per plan", "nonzero groups per plan",
                    "RMS"],
                   ([m, str(H), bits_text(c), bits_text(c, "wire_bits"),
                     f"{mean(c, 'datagrams_sent') / mean(c, 'packets_sent'):.3g}", f"{mean(c, 'nonzero_groups'):.3g}",
                     rms_text(c)]
                    for m in v.methods for H in v.horizons for c in [v.loss_cell(m, H, lossless)]))
    if v.trigger_horizons:
        lines += ["", "## Event-triggered sending (ℓ1)", "",
                  "Periodic: the loss table's cell of the same H and p. Packets: the periods that sent, of "
                  f"{v.periods}.", ""]
        body = []
        for H in v.trigger_horizons:
            for p in v.trigger_losses:
                for th in [None, *v.thresholds]:
                    c = v.loss_cell("l1", H, p) if th is None else v.get("trigger", "l1", H, p, threshold=th)
                    body.append([str(H), f"{p:g}", "periodic" if th is None else f"{th:g}", rms_text(c), bits_text(c),
                                 bits_text(c, "wire_bits"), f"{mean(c, 'packets_sent'):.1f}",
                                 f"{mean(c, 'state_wire_bits'):.0f}"])
        lines += table(["H", "p", "threshold", "RMS", "payload bits", "wire bits", "packets", "state wire bits"], body)
    if v.few:
        lines += ["", f"## ℓ1 with the default {FEW_ITERATIONS} FISTA iterations", ""]
        lines += table(["H", "iterations", *(f"p = {p:g}" for p in v.bernoulli), f"payload bits (p = {lossless:g})"],
                       ([str(H), str(it), *(rms_text(v.loss_cell("l1", H, p, iterations=it)) for p in v.bernoulli),
                         bits_text(v.loss_cell("l1", H, lossless, iterations=it))]
                        for H in v.few for it in (FEW_ITERATIONS, L1_ITERATIONS)))
    pairs = fmu_pairs(v)
    if pairs:
        lines += ["", "## The FMU path, spot-checked", ""]
        lines += table(["cell", "seed", "RMS exact", "RMS FMU", "relative difference", "payload bits exact / FMU"],
                       ([describe(f), str(f["seed"]), f"{e['rms']:.10g}", f"{f['rms']:.10g}",
                         f"{f['rms'] / e['rms'] - 1:.2g}", f"{e['payload_bits']:.0f} / {f['payload_bits']:.0f}"]
                        for f, e in pairs))
    lines += render_unstable(v)
    lines += ["", "![RMS against loss and bits against H](ppc.png)"]
    if v.trigger_horizons:
        lines += ["", "![the event trigger against its threshold](ppc_trigger.png)"]
    if v.laws:
        lines += ["", "![the unstable plant: runs that diverged against loss](ppc_unstable.png)"]
    return "\n".join(lines) + "\n"


def render_unstable(v: View) -> list[str]:
    """The unstable plant's tables: runs that diverged, the bounded runs' RMS, the L2 loop's proven bounds."""
    if not v.laws:
        return []
    n, heads = len(v.unstable_seeds), [f"p = {p:g}" for p in v.unstable_losses]
    q0 = v.unstable_losses[0]
    rows_ = [(law, H) for law in v.laws for H in v.unstable_horizons]
    lines = ["", f"## Unstable plant: runs that diverged (of {n} seeds)", "",
             "The `unstable` preset (the paper's loop with poles +0.1 and −5: open-loop unstable) on the exact path, "
             f"Bernoulli loss per datagram, {v.periods} periods, the same {n} seeds; ℓ1 at {L1_ITERATIONS} FISTA "
             "iterations and each μ (`control.mu`), L2 at the default μ₂. A run diverged when ‖x‖ exceeded "
             f"`sim.divergence_bound` = {unstable_defaults()[1]:g} (verdict `unstable`; the run stops there); at rest: "
             "a run that did not diverge because its plant applied no plan at all and stayed at x = 0. Payload bits "
             f"and datagrams per plan at p = {q0:g}, mean over the seeds.", ""]
    lines += table(["law", "H", *heads, f"payload bits (p = {q0:g})", "datagrams per plan"],
                   ([law_label(law), str(H), *(diverged_text(v.unstable(law, H, p)) for p in v.unstable_losses),
                     bits_text(c), f"{mean(c, 'datagrams_sent') / mean(c, 'packets_sent'):.3g}"]
                    for law, H in rows_ for c in [v.unstable(law, H, q0)]))
    lines += ["", "## Unstable plant: RMS of the runs that did not diverge", "",
              "Mean [min, max] over the bounded runs of each cell, at rest included (–: every run diverged).", ""]
    lines += table(["law", "H", *heads], ([law_label(law), str(H), *(rms_text(bounded(v.unstable(law, H, p)))
                                                                      for p in v.unstable_losses)] for law, H in rows_))
    hb = bound_horizons(v)
    if hb:
        lines += ["", "## The L2 loop's proven dropout bounds (unstable plant)", "",
                  f"`{STABILITY_COMMAND}`: the joint spectral radius ρ̂ of the L2 loop's maps from one applied plan to "
                  "the next under every pattern of at most D consecutive lost plans (the plant playing the buffered "
                  f"plan, then hold), over the products up to length {BOUND_LENGTH} (the command's default goes "
                  "further and tightens the bounds); computed when this report is rendered.", ""]
        lines += table(["H", *(f"D = {D}" for D in BOUND_DROPOUTS)],
                       ([str(H), *(f"{b.verdict} ({b.lower:.3g} ≤ ρ̂ ≤ {b.upper:.3g})"
                                   for b in (proven(H, D) for D in BOUND_DROPOUTS))] for H in hb))
    return lines


def describe(r: dict[str, Any]) -> str:
    s = f"{r['method']} H = {r['horizon']}, {loss_label(r['loss'], r['burst'])}"
    return s + ("" if r["threshold"] is None else f", event {r['threshold']:g}")


# -- the figures --------------------------------------------------------------------------------------------
def _band(ax, xs, cells_, label, median: bool = False):
    """The mean RMS over the seeds with its min–max band (and the median dotted)."""
    m = [mean(c, "rms") for c in cells_]
    lo = [float(np.min(values(c, "rms"))) for c in cells_]
    hi = [float(np.max(values(c, "rms"))) for c in cells_]
    line, = ax.plot(xs, m, marker="o", ms=3, label=label)
    ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.1)
    if median:
        ax.plot(xs, [float(np.median(values(c, "rms"))) for c in cells_], ":", color=line.get_color())
    return line


def _ticks(ax, xs, labels) -> None:
    from matplotlib.ticker import NullFormatter
    ax.set_xticks(xs, labels)
    ax.xaxis.set_minor_formatter(NullFormatter())


def plot(rows: Sequence[dict[str, Any]], path):
    """ppc.png: RMS against Bernoulli loss per H (ℓ1, L2), RMS against burst length (ℓ1), bits against H."""
    from .figures import _plt, _save
    plt = _plt()
    v = View(rows)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, m in zip(axes[0], METHODS):
        for H in v.horizons:
            if m in v.methods:
                _band(ax, v.bernoulli, [v.loss_cell(m, H, p) for p in v.bernoulli], f"H = {H}", median=True)
        ax.set(xlabel="Bernoulli loss probability p (per datagram)", ylabel="RMS error", yscale="log",
               title=f"{'ℓ1' if m == 'l1' else 'dense L2'} PPC: RMS against loss (dotted: median)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[1][0]
    p = v.columns[-1][0]
    if v.bursts and p in v.bernoulli:
        xs = [1 / (1 - p), *v.bursts]                   # a Bernoulli loss run has mean length 1/(1 − p)
        for H in v.horizons:
            _band(ax, xs, [v.loss_cell("l1", H, p), *(v.loss_cell("l1", H, p, b) for b in v.bursts)], f"H = {H}",
                  median=True)
        ax.set(xscale="log", xlabel=f"mean burst length [datagrams] at mean loss {p:g}", yscale="log",
               ylabel="RMS error", title="ℓ1 PPC: RMS against burst length (dotted: median)")
        _ticks(ax, xs, [f"Bernoulli\n{xs[0]:g}", *(f"{b:g}" for b in v.bursts)])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[1][1]
    lossless = 0.0 if 0.0 in v.bernoulli else v.columns[0][0]
    for m, color in zip(v.methods, ("C0", "C3")):
        for col, ls in (("payload_bits", "-"), ("wire_bits", "--")):
            ax.plot(v.horizons, [mean(v.loss_cell(m, H, lossless), col) for H in v.horizons], ls, marker="o", ms=3,
                    color=color, label=f"{m} {col.replace('_', ' ')}")
    ax.set(xscale="log", yscale="log", xlabel="horizon H [periods]", ylabel=f"bits per period (p = {lossless:g})",
           title="what a plan costs")
    _ticks(ax, v.horizons, [str(H) for H in v.horizons])
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_trigger(rows: Sequence[dict[str, Any]], path):
    """ppc_trigger.png: the event trigger's RMS and bits against its threshold, the periodic loop dashed."""
    from .figures import _plt, _save
    plt = _plt()
    v = View(rows)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    xs = np.arange(len(v.thresholds))
    for H in v.trigger_horizons:
        for p in v.trigger_losses:
            ev = [v.get("trigger", "l1", H, p, threshold=th) for th in v.thresholds]
            line = _band(axes[0], xs, ev, f"H = {H}, p = {p:g}")
            per = v.loss_cell("l1", H, p)
            axes[0].axhline(mean(per, "rms"), color=line.get_color(), ls="--", lw=1)
            axes[1].plot(xs, [mean(c, "payload_bits") for c in ev], marker="o", ms=3, color=line.get_color(),
                         label=f"H = {H}, p = {p:g}")
            axes[1].axhline(mean(per, "payload_bits"), color=line.get_color(), ls="--", lw=1)
    for ax, ylabel in zip(axes, ("RMS error", "payload bits per period")):
        ax.set_xticks(xs, [f"{th:g}" for th in v.thresholds])
        ax.set(xlabel="trigger threshold (dashed: periodic sending)", ylabel=ylabel, yscale="log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title("event-triggered ℓ1 PPC: RMS")
    axes[1].set_title("event-triggered ℓ1 PPC: bits")
    return _save(plt, fig, path)


def plot_unstable(rows: Sequence[dict[str, Any]], path):
    """ppc_unstable.png: the share of the seeds that diverged against Bernoulli loss per H, one panel per law
    (dotted: diverged or at rest)."""
    from .figures import _plt, _save
    plt = _plt()
    v = View(rows)
    fig, axes = plt.subplots(1, len(v.laws), figsize=(3.6 * len(v.laws) + 1, 4.2), squeeze=False)
    for ax, law in zip(axes[0], v.laws):
        for H in v.unstable_horizons:
            cs = [v.unstable(law, H, p) for p in v.unstable_losses]
            line, = ax.plot(v.unstable_losses, [len(diverged(c)) / len(c) for c in cs], marker="o", ms=3,
                            label=f"H = {H}")
            ax.plot(v.unstable_losses, [(len(diverged(c)) + len(at_rest(c))) / len(c) for c in cs], ":",
                    color=line.get_color())
        ax.set(xlabel="Bernoulli loss probability p (per datagram)", ylim=(-0.03, 1.03),
               title=f"unstable plant, {law_label(law)}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("share of the seeds that diverged (dotted: or at rest)")
    return _save(plt, fig, path)


def write_all(rows: Sequence[dict[str, Any]], out, command: str) -> dict[str, Any]:
    from pathlib import Path
    from . import summary_csv
    out = Path(out)
    csv_path = summary_csv.write(rows, COLUMNS, out / "ppc.csv", 10)
    back = summary_csv.read(csv_path, COLUMNS, TEXT, INTEGERS)
    md = out / "ppc.md"
    md.write_text(render(back, command))
    paths = {"csv": csv_path, "md": md, "png": plot(back, out / "ppc.png")}
    if View(back).trigger_horizons:
        paths["trigger_png"] = plot_trigger(back, out / "ppc_trigger.png")
    if View(back).laws:
        paths["unstable_png"] = plot_unstable(back, out / "ppc_unstable.png")
    return paths
