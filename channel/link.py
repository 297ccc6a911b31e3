"""One-direction packet link model in simulated time.

A :class:`Link` carries opaque datagrams (each one MAVLink frame) through a FIFO bottleneck line followed by
a lossy, jittery propagation path. For datagram *i* of ``L_i`` bytes sent at ``s_i``::

    w_i     = L_i + overhead_bytes                       bytes on the wire (IPv4 + UDP headers by default)
    start_i = max(s_i, end_{i-1})                        FIFO: transmission begins when the line is free
    end_i   = a + 8 * sum(w_j for j in busy period, j <= i) / rate_bps
                                                         a = time the current busy period began; the sum is an
                                                         integer, so there is no ``t += dt`` drift
    base_i  = max(end_i + delay_s + jitter_s * U_i, base_{i'})
                                                         U_i ~ Uniform[0, 1); i' = the previous datagram that was
                                                         not held back: jitter alone never reorders
    arr_i   = base_i + reorder_delay_s * [held_i]        held_i ~ Bernoulli(reorder): later datagrams overtake
    arr_i'  = arr_i + duplicate_delay_s                  arrival of the extra copy, if duplicated

``rate_bps=None`` makes the line infinitely fast (``end_i = s_i``, never a queue).

Semantics chosen (documented here because the caller's results depend on them):

* Queue: ``queue_bytes`` bounds the wire bytes ``w_j`` waiting behind the datagram in service. A datagram
  that would overflow it is tail-dropped at ``s_i`` (fate ``lost``, cause ``queue``); it never uses the line.
* Loss happens in flight: a randomly lost datagram *did* occupy the line (counted in ``bytes_on_wire``) and
  stays ``in_flight`` until its would-be arrival ``arr_i``, when its fate becomes ``lost`` — an observer
  cannot tell lost from late before that.
* Gilbert–Elliott (``burst=(p_gb, p_bg)``): a two-state chain advanced once per datagram that reaches the
  line, starting in the good state. The datagram is lost with probability ``loss`` (good, cause ``random``)
  or ``loss_bad`` (bad, cause ``burst``) in the current state, then the chain transitions. With
  ``loss_bad=1`` the mean burst length is ``1 / p_bg``.
* Corruption: with probability ``corrupt`` per datagram, exactly one uniformly chosen bit of the datagram
  (the frame bytes, not the headers) is flipped. The duplicate copy carries the same bytes.
* Duplication happens after the bottleneck (e.g. a link-layer retransmission): the copy does not use the
  line and arrives ``duplicate_delay_s`` after the original (same arrival time by default, ordered after it).
* Randomness: every datagram consumes the same fixed number of uniforms from ``numpy.random.default_rng
  (seed)``, whatever the configuration, so changing one impairment does not reshuffle the others.
* Ordering: deliveries come out sorted by ``(arrival time, id, copy)``. All decisions are made at ``send``,
  so the deliveries do not depend on how often ``deliver_until`` is called.
"""
from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["Delivery", "Fate", "FateLedger", "Link", "LinkConfig", "LinkStats", "LOSS_CAUSES"]

LOSS_CAUSES = ("random", "burst", "queue")

# Column of each per-datagram uniform in the pre-drawn block.
_U_LOSS, _U_GE, _U_JITTER, _U_DUP, _U_REORDER, _U_CORRUPT, _U_BIT = range(7)
_N_UNIFORMS = 7
_BLOCK = 1024  # datagrams per pre-drawn block: one numpy call instead of one per datagram


@dataclass(frozen=True)
class LinkConfig:
    """Link parameters; times in seconds of simulated time. Defaults are the ideal link."""

    rate_bps: float | None = None  # None = infinitely fast line; counts every byte on the wire
    overhead_bytes: int = 28  # per datagram: IPv4 (20) + UDP (8) headers
    queue_bytes: int | None = None  # wire bytes waiting behind the one in service; None = unbounded
    delay_s: float = 0.0  # propagation delay
    jitter_s: float = 0.0  # extra delay ~ Uniform[0, jitter_s), FIFO-preserving
    loss: float = 0.0  # loss probability (in the good state when burst is set)
    burst: tuple[float, float] | None = None  # Gilbert–Elliott (p_good_to_bad, p_bad_to_good)
    loss_bad: float = 1.0  # loss probability in the bad state
    duplicate: float = 0.0  # probability a datagram is delivered twice
    duplicate_delay_s: float = 0.0  # the copy arrives this long after the original
    reorder: float = 0.0  # probability a datagram is held back by reorder_delay_s
    reorder_delay_s: float = 0.0
    corrupt: float = 0.0  # probability per datagram of flipping exactly one bit
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, value: object, allowed: str) -> ValueError:
            return ValueError(f"LinkConfig.{name}={value!r} is invalid: must be {allowed}")

        if self.rate_bps is not None and not (math.isfinite(self.rate_bps) and self.rate_bps > 0):
            raise bad("rate_bps", self.rate_bps, "a finite number > 0, or None for an infinite rate")
        for name in ("overhead_bytes", "queue_bytes"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise bad(name, value, "an integer >= 0" + (" or None" if name == "queue_bytes" else ""))
        for name in ("delay_s", "jitter_s", "duplicate_delay_s", "reorder_delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise bad(name, value, "a finite number of seconds >= 0")
        for name in ("loss", "loss_bad", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise bad(name, value, "a probability in [0, 1]")
        if self.burst is not None:
            if len(self.burst) != 2 or not all(0.0 <= p <= 1.0 for p in self.burst):
                raise bad("burst", self.burst, "None or (p_good_to_bad, p_bad_to_good), both in [0, 1]")

    @property
    def is_ideal(self) -> bool:
        """True when the link delivers every datagram instantly, intact and exactly once."""
        return (
            self.rate_bps is None
            and self.delay_s == 0.0
            and self.jitter_s == 0.0
            and self.loss == 0.0
            and (self.burst is None or self.burst[0] == 0.0 or self.loss_bad == 0.0)
            and self.duplicate == 0.0
            and (self.reorder == 0.0 or self.reorder_delay_s == 0.0)
            and self.corrupt == 0.0
        )


@dataclass(frozen=True)
class Delivery:
    """One datagram copy coming out of the link."""

    id: int
    t_sent: float
    t_arrival: float
    data: bytes
    duplicate: bool  # True for the extra copy of a duplicated datagram
    corrupted: bool  # True if one bit of data was flipped
    tag: object


class Fate(NamedTuple):
    """Where a datagram id stands: state is "in_flight", "delivered" or "lost"; cause is set when lost."""

    state: str
    cause: str | None = None


@dataclass(frozen=True)
class LinkStats:
    """Counters as of the latest ``deliver_until`` horizon; counts are of datagram ids unless noted."""

    sent: int
    delivered: int  # ids delivered (first copy)
    lost_random: int
    lost_burst: int
    lost_queue: int
    in_flight: int  # queued, on the line or propagating (including those that will turn out lost)
    duplicated: int  # extra copies delivered (not in `delivered`)
    reordered: int  # delivered ids that were held back
    corrupted: int  # delivered ids with a flipped bit
    bytes_on_wire: int  # wire bytes committed to the line (all but queue drops), counted at send
    bits_on_wire: int

    @property
    def lost(self) -> int:
        return self.lost_random + self.lost_burst + self.lost_queue

    @property
    def lost_by_cause(self) -> dict[str, int]:
        return {cause: getattr(self, "lost_" + cause) for cause in LOSS_CAUSES}

    @property
    def balanced(self) -> bool:
        """The fate ledger: every id sent is delivered, lost or still in flight, exactly once."""
        return self.sent == self.delivered + self.lost + self.in_flight


class _Event:
    """A pending arrival: a delivery, or the moment a lost datagram's fate is settled (delivery is None)."""

    __slots__ = ("delivery", "cause", "held")

    def __init__(self, delivery: Delivery | None, cause: str | None, held: bool):
        self.delivery = delivery
        self.cause = cause
        self.held = held


def same_instant(t: float) -> float:
    """How far apart two times may be and still be one instant: 1e-12 relative (at least 1e-12 s).  Times
    here are sums of floats — kT + T and (k+1)T differ by an ulp — so a deadline kT + T holds a frame sent at
    kT with a delay of T whichever way the sums round (``cosim.network.channel``), and a send at (k+1)T is
    not "before" a horizon that rounding put an ulp later."""
    return 1e-12 * max(1.0, abs(t))



def checked_send_time(t: float, last_send: float, horizon: float, who: str) -> float:
    """``t`` as a float, or ValueError: a send time is finite, not before the previous send (``who`` must
    send in time order) and not before the ``deliver_until`` horizon, so that nothing arrives in a past
    that was already reported — up to rounding: a time within twice ``same_instant`` of the horizon is at it
    (what it sends arrives no earlier than the deliveries already reported, as far as times can tell)."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"send time must be finite, got {t!r}")
    if t < last_send:
        raise ValueError(f"send time {t!r} is before the previous send at {last_send!r}: {who} in time order")
    if t < horizon - 2.0 * same_instant(horizon):
        raise ValueError(f"send time {t!r} is before deliver_until's horizon {horizon!r}: "
                         "send everything due at a time before asking for deliveries past it")
    return t


#: settled fates a ledger keeps by id (behind them, only counts): a long or flooded run holds memory flat
FATE_WINDOW = 65536


class FateLedger:
    """Where each datagram handed to a link stands, by id: its fate, the cause of a loss, the running counters
    that ``stats`` reports, and the heap of pending arrivals.  ``Link`` and a shared medium's ports
    (``channel.medium.MediumPort``) keep the same ledger, so a ``NetworkChannel`` reads either alike.

    Bounded: fates are kept for a window of ids — every id from the oldest still in flight on, and at least
    the last ``FATE_WINDOW``; settled ids behind that are only counted (``ledger`` still tallies every id)."""

    def __init__(self) -> None:
        self._events: list[tuple] = []  # heap keyed by arrival time first
        self._fates: deque[str] = deque()  # by id − self._base
        self._base = 0                     # the id of _fates[0]
        self._forgotten = {"delivered": 0, "lost": 0}
        self._causes: dict[int, str] = {}
        self._counts = dict.fromkeys(
            ("sent", "delivered", "lost_random", "lost_burst", "lost_queue", "duplicated", "reordered",
             "corrupted", "bytes_on_wire", "in_flight"), 0)

    def next_event_time(self) -> float | None:
        """Earliest pending arrival (or loss settlement) time, or None if nothing is in flight."""
        return self._events[0][0] if self._events else None

    def _new_id(self) -> int:
        """The id of a datagram entering the link (in flight); forgets the oldest settled fates beyond the window."""
        id_ = self._base + len(self._fates)
        self._fates.append("in_flight")
        while len(self._fates) > FATE_WINDOW and self._fates[0] != "in_flight":
            self._forgotten[self._fates.popleft()] += 1
            self._causes.pop(self._base, None)
            self._base += 1
        return id_

    def _set_fate(self, id_: int, state: str, cause: str | None = None) -> None:
        self._fates[id_ - self._base] = state
        if cause is not None:
            self._causes[id_] = cause

    def fate(self, id_: int) -> Fate:
        """Current fate of datagram ``id_`` as of the deliver_until horizon."""
        n = self._base + len(self._fates)
        if not 0 <= id_ < n:
            raise KeyError(f"no datagram with id {id_} (ids 0..{n - 1} were sent)")
        if id_ < self._base:
            raise KeyError(f"datagram {id_} settled long ago: its fate is forgotten (a ledger keeps the last "
                           f"{FATE_WINDOW} and every one in flight)")
        return Fate(self._fates[id_ - self._base], self._causes.get(id_))

    @property
    def stats(self) -> LinkStats:
        return LinkStats(bits_on_wire=8 * self._counts["bytes_on_wire"], **self._counts)

    def ledger(self) -> dict[str, int]:
        """Fates tallied id by id (independently of the running counters in ``stats``)."""
        tally = {**self._forgotten, "in_flight": 0}
        for state in self._fates:
            tally[state] += 1
        return tally


class Link(FateLedger):
    """Seeded, deterministic one-direction link; see the module docstring for the timing equations."""

    def __init__(self, cfg: LinkConfig | None = None):
        super().__init__()  # its event heap is keyed (t_arrival, id, copy)
        self.cfg = cfg if cfg is not None else LinkConfig()
        self._rng = np.random.default_rng(self.cfg.seed)
        self._uniforms: list[list[float]] = []
        self._u_next = 0
        self._t_last_send = -math.inf
        self._horizon = -math.inf
        # Line state: busy period anchor, integer bits sent since it, and when the line frees up.
        self._busy_since = -math.inf
        self._busy_bits = 0
        self._line_free = -math.inf
        self._waiting: deque[tuple[float, int]] = deque()  # (start, wire bytes) of queued datagrams
        self._waiting_bytes = 0
        self._fifo_floor = -math.inf
        self._bad_state = False

    @classmethod
    def ideal(cls, seed: int = 0) -> Link:
        """A link that delivers every datagram at its send time, intact and exactly once."""
        return cls(LinkConfig(seed=seed))

    def _draw(self) -> list[float]:
        if self._u_next == len(self._uniforms):
            # Python floats, so decisions are plain bools and counters stay plain ints.
            self._uniforms = self._rng.random((_BLOCK, _N_UNIFORMS)).tolist()
            self._u_next = 0
        row = self._uniforms[self._u_next]
        self._u_next += 1
        return row

    def send(self, t: float, datagram: bytes, tag: object = None) -> int:
        """Hand ``datagram`` to the link at simulated time ``t``; returns its id (0, 1, 2, ...).

        Send times must be non-decreasing and not before the latest ``deliver_until`` horizon, so that
        nothing can arrive in a past that was already reported.
        """
        t = self._t_last_send = checked_send_time(t, self._t_last_send, self._horizon, "send")
        data = bytes(datagram)
        cfg = self.cfg
        u = self._draw()
        id_ = self._new_id()
        self._counts["sent"] += 1
        self._counts["in_flight"] += 1
        wire = len(data) + cfg.overhead_bytes

        if cfg.rate_bps is None:
            end = t
        else:
            if t >= self._line_free:  # line idle: a new busy period starts now, nothing is waiting
                self._busy_since, self._busy_bits = t, 0
                self._waiting.clear()
                self._waiting_bytes = 0
            else:
                while self._waiting and self._waiting[0][0] <= t:  # these have entered service
                    self._waiting_bytes -= self._waiting.popleft()[1]
                if cfg.queue_bytes is not None and self._waiting_bytes + wire > cfg.queue_bytes:
                    self._settle(id_, "lost", "queue")
                    return id_
            start = self._line_free if t < self._line_free else t
            self._busy_bits += 8 * wire
            end = self._busy_since + self._busy_bits / cfg.rate_bps
            self._line_free = end
            if start > t:
                self._waiting.append((start, wire))
                self._waiting_bytes += wire
        self._counts["bytes_on_wire"] += wire

        cause = None
        if cfg.burst is None:
            if u[_U_LOSS] < cfg.loss:
                cause = "random"
        else:
            if u[_U_LOSS] < (cfg.loss_bad if self._bad_state else cfg.loss):
                cause = "burst" if self._bad_state else "random"
            p_gb, p_bg = cfg.burst
            self._bad_state = u[_U_GE] >= p_bg if self._bad_state else u[_U_GE] < p_gb

        base = max(end + cfg.delay_s + cfg.jitter_s * u[_U_JITTER], self._fifo_floor)
        held = u[_U_REORDER] < cfg.reorder
        if held:
            arrival = base + cfg.reorder_delay_s
        else:
            arrival = self._fifo_floor = base

        if cause is not None:
            heapq.heappush(self._events, (arrival, id_, 0, _Event(None, cause, held)))
            return id_
        corrupted = u[_U_CORRUPT] < cfg.corrupt and len(data) > 0
        if corrupted:
            bit = min(int(u[_U_BIT] * 8 * len(data)), 8 * len(data) - 1)
            flipped = bytearray(data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
        first = Delivery(id_, t, arrival, data, False, corrupted, tag)
        heapq.heappush(self._events, (arrival, id_, 0, _Event(first, None, held)))
        if u[_U_DUP] < cfg.duplicate:
            copy_at = arrival + cfg.duplicate_delay_s
            copy = Delivery(id_, t, copy_at, data, True, corrupted, tag)
            heapq.heappush(self._events, (copy_at, id_, 1, _Event(copy, None, held)))
        return id_

    def _settle(self, id_: int, state: str, cause: str | None = None) -> None:
        self._set_fate(id_, state, cause)
        self._counts["in_flight"] -= 1
        if cause is None:
            self._counts["delivered"] += 1
        else:
            self._counts["lost_" + cause] += 1

    def deliver_until(self, t: float) -> list[Delivery]:
        """Datagram copies whose arrival time is <= ``t``, in arrival order; settles losses up to ``t``."""
        t = float(t)
        if math.isnan(t):
            raise ValueError("deliver_until time must not be NaN")
        self._horizon = max(self._horizon, t)
        out = []
        while self._events and self._events[0][0] <= t:
            _, id_, copy, ev = heapq.heappop(self._events)
            if ev.delivery is None:
                self._settle(id_, "lost", ev.cause)
                continue
            out.append(ev.delivery)
            if copy:
                self._counts["duplicated"] += 1
                continue
            self._settle(id_, "delivered")
            self._counts["reordered"] += ev.held
            self._counts["corrupted"] += ev.delivery.corrupted
        return out
