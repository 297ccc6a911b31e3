"""The reference r(t) = offset + Σ a sin(ωt) + Σ a cos(ωt) (the paper: sin 10t + cos 5t), and r sampled period by
period.

``reference`` computes r from plain numbers, so the loop (``cosim.assemble.reference_function``, from the
configuration) and a recording's writer process (``cosim.record.sink``, from the recording's head, with no
configuration code) compute the same values, bit for bit.

``PeriodSamples`` gives r(kT + t_n) for fixed offsets t_n within the period.  Every consumer asks for the same
row shape each period — the controller on its sample grid t_n (paper eq. for α: r[k] = r(kT + t_n)), the loop,
the verdict's open loop and the HIL plant node on the L + 1 DAC knots for the error e_k = y − r.  One
vectorised evaluation per block of ``BLOCK`` periods replaces one call (a numpy sin/cos pass and its overhead,
≈ 5 µs) per period.  Times are kT + t_n from the integer k (never accumulated), computed as (k·T) + t_n
elementwise, so a row is the per-period call's array to the bit.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

BLOCK = 64                 # periods per evaluation (64 × (L+1) doubles: 400 KB at L = 800)


def reference(t: np.ndarray, offset: float, sins: Sequence[Sequence[float]],
              coss: Sequence[Sequence[float]]) -> np.ndarray:
    """r at the times ``t`` (s): ``offset`` plus a·sin(ωt) for each [a, ω] of ``sins`` and a·cos(ωt) for each
    of ``coss``, added in that order."""
    t = np.asarray(t, dtype=float)
    out = np.full(t.shape, offset)
    for a, w in sins:
        out += a * np.sin(w * t)
    for a, w in coss:
        out += a * np.cos(w * t)
    return out


class PeriodSamples:
    """``samples(k)`` = r(kT + offsets), read-only, from blocks of ``BLOCK`` periods evaluated at once."""

    def __init__(self, r: Callable[[np.ndarray], np.ndarray], period: float, offsets: np.ndarray,
                 block: int = BLOCK, periods: int | None = None) -> None:
        self.r, self.period, self.block = r, float(period), int(block)
        self.periods = periods                       # a run's length: no block evaluates periods past it
        self.offsets = np.asarray(offsets, dtype=float)
        self.index = -1                              # the block held in ``rows``
        self.rows = np.empty((0, self.offsets.size))

    def load(self, k: int) -> int:
        """Hold the block of period k (evaluated if it is not held); its row for k."""
        index, row = divmod(k, self.block)
        if index != self.index or row >= len(self.rows):
            first = index * self.block
            count = self.block if self.periods is None else max(min(self.block, self.periods - first), row + 1)
            ks = first + np.arange(count)
            rows = np.asarray(self.r(ks[:, None] * self.period + self.offsets[None, :]), dtype=float)
            rows.flags.writeable = False
            self.rows, self.index = rows, index
        return row

    def __call__(self, k: int) -> np.ndarray:
        row = self.load(k)                           # first: it may replace ``rows``
        return self.rows[row]
