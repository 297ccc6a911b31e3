"""What one closed-loop run produced: ``Result``, one row per completed period, and its summary."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .config import Config
from .model.metrics import rms, to_db
from .plant.interface import PeriodTrace


class Timing(NamedTuple):
    """When period k's events happened, in seconds after kT."""
    state_s: float                  # σ_k: x[k] (or the state used) at the controller
    send_s: float                   # θ[k] handed to the link: σ_k + c_k
    arrival_s: float | None         # θ̂[k]'s last frame arrived (None: not within the period)
    actuation_delay_s: float | None  # jτ: θ̂[k] took over at this knot (None: it did not arrive)


class PeriodVectors(NamedTuple):
    """The vectors of one period: θ[k], θ̂[k] as applied, and y, u on the communication grid."""
    theta: np.ndarray
    theta_hat: np.ndarray
    trace: PeriodTrace


KEEP = ("scalars", "vectors", "traces")


@dataclass
class Result:
    """Everything one run produced; per-period arrays have one row per completed period.

    What a run keeps in memory is ``keep`` (``cosim.loop.run``'s argument): ``scalars`` keeps the
    per-period scalars and x[k] only, so memory stays flat however long the run (the CLI streams the
    vectors to the recording instead); ``vectors`` (the default) adds θ[k] and θ̂[k]; ``traces`` adds y and
    u on the communication grid (17.6 KB per period at L = 800).  The latest period's vectors are
    always at hand (``vectors(k)``) for an ``on_period`` hook.
    """

    config: Config
    keep: str = "vectors"
    verdict: str = "ok"                    # ok | unstable | failed
    message: str = ""
    theta: list[np.ndarray] = field(default_factory=list)      # θ[k] (basis coordinates)
    theta_hat: list[np.ndarray] = field(default_factory=list)  # θ̂[k] applied by the DAC
    x: list[np.ndarray] = field(default_factory=list)          # x[k] at the start of period k
    x_final: np.ndarray | None = None
    nonzeros: list[int] = field(default_factory=list)
    groups: list[int] = field(default_factory=list)            # nonzero groups (transmitted units)
    error_sq: list[float] = field(default_factory=list)        # ‖e_k‖₂²
    traces: list[PeriodTrace] = field(default_factory=list)
    controller_us: list[float] = field(default_factory=list)
    timing: list[Timing] = field(default_factory=list)
    plan_source: list[tuple[int, int] | None] = field(default_factory=list)   # H > 1: (p, entry) played, per k
    triggered: list[tuple[bool, str, float | None]] = field(default_factory=list)  # event trigger: sent, why, Δ
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    latest: PeriodVectors | None = None    # the last completed period's vectors, whatever ``keep`` is

    def add_vectors(self, theta: np.ndarray, theta_hat: np.ndarray, trace: PeriodTrace) -> None:
        """Period k's vectors (called once per completed period, before its scalars are appended)."""
        self.latest = PeriodVectors(theta, theta_hat, trace)
        if self.keep != "scalars":
            self.theta.append(theta)
            self.theta_hat.append(theta_hat)
        if self.keep == "traces":
            self.traces.append(trace)

    def vectors(self, k: int) -> PeriodVectors:
        """θ[k], θ̂[k] and the trace of period k: kept ones, or the latest period's."""
        if len(self.traces) > k:
            return PeriodVectors(self.theta[k], self.theta_hat[k], self.traces[k])
        if self.latest is not None and k == self.periods - 1:
            return self.latest
        raise KeyError(f"period {k}'s vectors were not kept (Result.keep = {self.keep!r}; "
                       "run(..., keep='traces') keeps them all)")

    @property
    def periods(self) -> int:
        return len(self.error_sq)

    @property
    def rms(self) -> float:
        return rms(np.array(self.error_sq), self.config["sim.period"])

    @property
    def error_db(self) -> np.ndarray:
        return to_db(np.sqrt(np.array(self.error_sq)))

    @property
    def average_sparsity(self) -> float:
        return float(np.mean(self.nonzeros)) if self.nonzeros else float("nan")

    def time_grid(self) -> np.ndarray:
        """Absolute times of every trace sample (period k: kT + iτ, i = 0..L)."""
        L, T = self.config["sim.steps_per_period"], self.config["sim.period"]
        i = np.arange(L + 1)
        return np.concatenate([(k * L + i) * (T / L) for k in range(self.periods)]) if self.periods else np.empty(0)

    def timing_summary(self) -> dict[str, Any] | None:
        """Actuation delays d_k (θ̂[k] took over at kT + d_k), over the periods whose θ̂ arrived."""
        if not self.timing:
            return None
        d = np.array([t.actuation_delay_s for t in self.timing if t.actuation_delay_s is not None], dtype=float)
        send = np.array([t.send_s for t in self.timing], dtype=float)
        stat = (lambda a, f: float(f(a)) if a.size else None)
        return {"periods_applied": int(d.size), "periods_not_arrived": len(self.timing) - int(d.size),
                "periods_delayed": int(np.count_nonzero(d > 0)),
                "actuation_delay_s": {"mean": stat(d, np.mean), "median": stat(d, np.median),
                                      "max": stat(d, np.max), "min": stat(d, np.min)},
                "send_s": {"mean": stat(send, np.mean), "max": stat(send, np.max)}}

    def plan_summary(self) -> dict[str, Any] | None:
        """With plans (control.horizon > 1): how many periods ended on a new plan's entry 0, on a buffered
        plan's entry j ≥ 1 (its newer plans lost or late), or on the dropout rule (the plan exhausted)."""
        if not self.plan_source:
            return None
        entries: dict[str, int] = {}
        for src in self.plan_source:
            key = "dropout_rule" if src is None else f"entry_{src[1]}"
            entries[key] = entries.get(key, 0) + 1
        return {"horizon": self.config["control.horizon"], "periods_by_entry": dict(sorted(entries.items())),
                "periods_on_buffered_plan": sum(1 for s in self.plan_source if s is not None and s[1] > 0),
                "periods_plan_exhausted": sum(1 for s in self.plan_source if s is None)}

    def summary(self) -> dict[str, Any]:
        s = {
            "verdict": self.verdict,
            "message": self.message,
            "periods_completed": self.periods,
            "periods_requested": self.config["sim.periods"],
            "rms_error": self.rms if self.periods else None,
            "average_sparsity": self.average_sparsity if self.periods else None,
            "nonzero_count_convention": self.config["metrics.nonzero_count"],
            "n_coeffs": self.config.n_coeffs,
            "final_state": None if self.x_final is None else [float(v) for v in self.x_final],
            "controller_median_us": float(np.median(self.controller_us)) if self.controller_us else None,
            "timing": self.timing_summary(),
            **({"plan": self.plan_summary()} if self.plan_source else {}),
            "wall_time_s": self.wall_s,
            "config": self.config.nested(),
        }
        s.update(self.extra)
        return s
