"""The PPC study's rows grouped into cells (``View``: every seed of one task of ``grid``) and what the
findings and the report say of a cell: means and spans, shares, the unstable plant's diverged runs, and the L2
loop's proven dropout bounds (``proven``, computed when the report is rendered).
"""
from __future__ import annotations

import functools
import math
from typing import Any, Sequence

import numpy as np

from .grid import BOUND_DROPOUTS, BOUND_HORIZONS, BOUND_LENGTH, FEW_ITERATIONS, L1_ITERATIONS, METHODS, cells, key_of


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


def late(cell: Sequence[dict]) -> list[dict]:
    """The runs whose first packet the plant applied came after period 0 (or never came)."""
    return [r for r in cell if r["first_applied"] != 0]


def on_time(cell: Sequence[dict]) -> list[dict]:
    return [r for r in cell if r["first_applied"] == 0]


def fmu_pairs(v: View) -> list[tuple[dict, dict]]:
    """(FMU row, its exact twin: the same cell of another family, the same seed) for every FMU row."""
    exact = {(key_of(r)[1:-2], r["seed"]): r for r in v.rows if r["plant"] == "exact"}
    return [(r, exact[(key_of(r)[1:-2], r["seed"])]) for r in v.rows
            if r["plant"] == "fmu" and (key_of(r)[1:-2], r["seed"]) in exact]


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
    from ...config import resolve
    cfg = resolve("unstable")
    return cfg["control.mu2"], cfg["sim.divergence_bound"]


def law_label(law: tuple[str, float | None]) -> str:
    return f"ℓ1 μ = {law[1]:g}" if law[0] == "l1" else f"L2 μ₂ = {unstable_defaults()[0]:g}"


@functools.lru_cache(maxsize=None)
def proven(horizon: int, dropouts: int):
    """The L2 loop's dropout bounds on the unstable plant (``cosim.studies.stability.dropouts.Bounds``), as
    ``STABILITY_COMMAND`` computes them, over the products up to length ``BOUND_LENGTH``."""
    from ...config import resolve
    from ..stability.dropouts import bounds, interval_maps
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
