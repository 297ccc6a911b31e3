"""The paper's ideal channel, and the interface every channel offers the loop.

A channel sits between the controller and the DAC (``transfer``: θ[k] → θ̂[k]) and between the sensor
and the controller (``sense``: x[k] → what the controller sees); ``cosim.network.channel.NetworkChannel``
is the real wire path.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Channel(Protocol):
    def transfer(self, k: int, theta: np.ndarray) -> np.ndarray: ...
    def sense(self, k: int, x: np.ndarray) -> np.ndarray: ...


class IdealChannel:
    """The paper's assumption: θ[k] and x[k] arrive unchanged, without delay or loss."""

    def transfer(self, k: int, theta: np.ndarray) -> np.ndarray:
        return theta

    def sense(self, k: int, x: np.ndarray) -> np.ndarray:
        return x
