"""The paper's ideal channel, and the interface every channel offers the loop.

A channel sits between the sensor and the controller (``sense``: x[k] → the state the controller has,
and when) and between the controller and the actuator (``transfer``: θ[k] sent at ``send_s`` → θ̂[k]
and the instant its last frame arrived, or nothing).  Times are offsets from the period start kT in
simulated seconds.  ``cosim.network.channel.NetworkChannel`` is the real wire path; the ideal channel
delivers everything unchanged at the instant it is sent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Sensed:
    """The state the controller computes θ[k] from (x[k], or an older one) and when it has it; with
    event-triggered sending, the period of the newest plan the plant held when it sent that state."""
    x: np.ndarray
    at_s: float
    plan_first: int | None = None


@dataclass(frozen=True)
class Arrival:
    """θ̂[k] as decoded at the plant, and the arrival of its last frame; None: not within period k."""
    theta_hat: np.ndarray | None
    at_s: float | None


class Channel(Protocol):
    def sense(self, k: int, x: np.ndarray, plan_first: int | None = None) -> Sensed: ...
    def transfer(self, k: int, theta: np.ndarray, send_s: float = 0.0) -> Arrival: ...


class IdealChannel:
    """The paper's assumption: θ[k] and x[k] arrive unchanged, without delay or loss.

    A θ[k] sent ``send_s`` ≥ ``period_s`` after kT (a compute time past the period) is not delivered in
    period k, as ``NetworkChannel`` counts it a ``compute_overrun``.
    """

    def __init__(self, period_s: float = math.inf):
        self.period_s = period_s

    def sense(self, k: int, x: np.ndarray, plan_first: int | None = None) -> Sensed:
        return Sensed(x, 0.0, plan_first)

    def transfer(self, k: int, theta: np.ndarray | None, send_s: float = 0.0) -> Arrival:
        """θ[k] (or a plan) as sent; None: nothing sent this period (event-triggered), nothing arrives."""
        if theta is None or not send_s < self.period_s:
            return Arrival(None, None)
        return Arrival(theta, send_s)


class ScriptedLossChannel(IdealChannel):
    """The ideal channel except that the packets of the periods in ``lost`` (or those for which ``lost(k)`` is
    true) never arrive: a loss pattern chosen by hand, as the dropout stability check replays its worst one."""

    def __init__(self, period_s: float, lost):
        super().__init__(period_s)
        self.lost = lost if callable(lost) else set(lost).__contains__

    def transfer(self, k: int, theta: np.ndarray | None, send_s: float = 0.0) -> Arrival:
        return Arrival(None, None) if self.lost(k) else super().transfer(k, theta, send_s)
