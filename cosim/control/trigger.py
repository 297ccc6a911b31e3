"""Event-triggered sending (``channel.trigger = event``): the controller computes every period but sends its
new plan only when what the plant will play without it has drifted too far (after Heemels, Johansson &
Tabuada, "An introduction to event-triggered and self-triggered control", CDC 2012, on this project's plans).

The plant's continuation.  The plant reports, with x[k] (PLANT_STATE's ``plan_first``), the period p of the
newest plan it holds; the controller keeps its own copy of every plan it sent in the last H periods.  Without
a new packet the plant plays, in periods k, k+1, …, k+H−1, that plan's entries θ[k+j|p] while p ≤ k+j ≤ p+H−1
and then the ``channel.dropout`` rule applied to the last command played (θ_pre = P θ: hold P = I,
last_value, zero; ``cosim.model.delay.pre_arrival_map``).  Call that continuation C[k] (H × N).

The rule, per period k with the new plan Θ[k]:

* **send** if the plant's plan has run out (H ≥ 2 and no entry of it is left for period k), or if nothing is
  known of the plant's plan (no report yet, or a plan this controller no longer holds);
* otherwise send iff  ‖R (Θ[k] − C[k])‖₂ > threshold · ‖R Θ[k]‖₂,  where R is the stacked map of
  ``cosim.control.ppc`` (H = 1: G) on all N grid points of every period of the horizon: the difference of
  the forced sampled outputs the two commands cause over the horizon, relative to the new plan's own (the
  free response H x is common to both and cancels).  ``threshold = 0`` sends whenever anything differs.

With H = 1 the plan is θ[k] and the continuation the dropout rule applied to θ[p]: the classic
event-triggered hold.  What the controller assumes is exact only if the plant's report is current: a lost
state frame leaves it with the previous report (the decision is then made on an older p).
"""
from __future__ import annotations

import math

import numpy as np


class EventTrigger:
    """The rule of the module docstring, in real coordinates.  ``R``: (H·N) × (H·n) stacked map; ``P``: the
    dropout rule's n × n map; ``horizon``: H."""

    def __init__(self, R: np.ndarray, P: np.ndarray, horizon: int, threshold: float):
        if not (math.isfinite(threshold) and threshold >= 0):
            raise ValueError(f"channel.trigger_threshold = {threshold!r}: must be a finite number >= 0")
        self.R, self.P, self.horizon, self.threshold = R, P, int(horizon), float(threshold)
        self.sent: dict[int, np.ndarray] = {}        # p → plan (H × n), the last H periods' plans sent
        self.last_delta: float | None = None
        self.last_reason = ""

    def continuation(self, k: int, p: int) -> np.ndarray | None:
        """C[k] of plan p (None: this controller does not hold plan p)."""
        plan = self.sent.get(p)
        if plan is None:
            return None
        H = self.horizon
        rows, last = [], None
        for j in range(k - p):                        # what played up to k−1: entries, then the rule
            last = plan[j] if j < H else self.P @ last
        for j in range(k - p, k - p + H):
            last = plan[j] if j < H else self.P @ last
            rows.append(last)
        return np.array(rows)

    def decide(self, k: int, plan: np.ndarray, reported: int | None) -> bool:
        """Send plan Θ[k] (H × n, real coordinates)?  ``reported``: the plan period the plant's last state
        carried (None: none yet)."""
        H = self.horizon
        if reported is None or reported not in self.sent or reported >= k:
            self.last_delta, self.last_reason = None, "plant's plan unknown"
            return True
        if H > 1 and k - reported >= H:
            self.last_delta, self.last_reason = None, "plan run out"
            return True
        diff = self.R @ (plan - self.continuation(k, reported)).ravel()
        own = float(np.linalg.norm(self.R @ plan.ravel()))
        d = float(np.linalg.norm(diff))
        self.last_delta = d / own if own > 0 else (math.inf if d > 0 else 0.0)
        self.last_reason = "drift"
        return self.last_delta > self.threshold

    def remember(self, k: int, plan: np.ndarray) -> None:
        """Plan Θ[k] was sent: keep it (and only the plans a plant can still be playing)."""
        self.sent[k] = np.array(plan, dtype=float).reshape(self.horizon, -1)
        for p in [p for p in self.sent if p <= k - max(self.horizon, 1) - 64]:
            del self.sent[p]
