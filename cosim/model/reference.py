"""The reference r(t) = offset + Σ a sin(ωt) + Σ a cos(ωt) (the paper: sin 10t + cos 5t) from plain numbers,
so that the loop (``cosim.assemble.reference_function``, from the configuration) and a recording's writer
process (``cosim.record.sink``, from the recording's head, with no configuration code) compute the same
values, bit for bit."""
from __future__ import annotations

from typing import Sequence

import numpy as np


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
