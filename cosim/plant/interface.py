"""What crosses the plant node's boundary each period: the DAC's output in (``DacOutput``), y and u on the
communication grid out (``PeriodTrace``).  Every plant — the FMU adapter and the exact LTI map — takes
the one and returns the other, so the loop and the HIL plant node treat them alike."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.dac import Dac


@dataclass
class DacOutput:
    """What the DAC hands the plant for one period: θ̂ (real coordinates) and the step program."""

    theta_real: np.ndarray
    values: np.ndarray   # u(iτ), i = 0..L−1
    slopes: np.ndarray   # du/dt on each step (0 for ZOH)
    dac: Dac

    @classmethod
    def of(cls, dac: Dac, theta_real: np.ndarray) -> "DacOutput":
        values, slopes = dac.segments(np.asarray(theta_real, dtype=float))
        return cls(np.asarray(theta_real, dtype=float), values, slopes, dac)


@dataclass
class PeriodTrace:
    """y and u on the communication grid of one period, i = 0..L (u at i = L is the left limit).

    ``y_extra``: y at the ``extra_times`` asked of ``advance`` (None otherwise).
    """

    y: np.ndarray
    u: np.ndarray
    y_extra: np.ndarray | None = None
