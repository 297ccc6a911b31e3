"""One medium that the frames of many loops cross, in both directions: who transmits when, and each frame's fate.

A :class:`Medium` serves ``stations`` (one per loop); each station has ports (``port(station, name)``,
e.g. ``"state"`` and ``"control"``) that offer the interface of :class:`channel.link.Link` a
``NetworkChannel`` uses (``send``, ``deliver_until``, ``fate``, ``stats``, ``cfg.overhead_bytes``), so a
loop's channel runs unchanged on a shared medium.  Times are in simulated seconds of the medium's clock; a
port may be shifted by a phase (a loop whose period k starts at phase + kT).

Every frame of ``w`` wire bytes (the frame + ``overhead_bytes``: IPv4 + UDP headers) takes ``8w / rate_bps``
on the line.  The medium decides lazily: ``deliver_until(t)`` makes every decision due at or before ``t``,
so it must be called only once everything sent at or before ``t`` has been sent (the fleet's event loop
orders its calls that way); a decision at τ uses only frames sent at or before τ, so a frame sent later never
changes the past.  After its transmission ends at ``end`` a frame arrives at
``end + delay_s + jitter_s·U`` (U ~ Uniform[0, 1), never reordering a port's frames) unless lost in flight
(probability ``loss``, drawn once per frame at its send: a lost frame did occupy the medium).

The rules of each ``kind`` (all non-preemptive: a frame on the line finishes):

* ``shared_fifo`` — one line that every frame queues for in the order sent (ties: the order of the
  ``send`` calls): ``start = max(sent, end of the previous frame)``.  The end of a frame is computed from
  the integer bits of its busy period, exactly as ``channel.link.Link`` does (a one-station shared_fifo is
  that link).
* ``priority`` — when the line frees (or a frame arrives at an idle line), the waiting frame of the
  highest priority starts: ``policy = "static"``, the station's ``priorities[station]`` (lower = first,
  CAN-like arbitration; default: the station index); ``"edf"``, the earliest absolute deadline
  (``sent + port.deadline_s``).  Ties: the earlier sent, then the lower id.
* ``tdma`` — a cycle of slots of ``slot_s`` each, slot j owned by station ``cycle[j mod len(cycle)]``
  (default: 0, 1, …, n−1), slot j beginning at ``j·slot_s``.  A station's frames wait, in the order sent,
  for the station's own slots; a frame (headers included, sent once: the medium fragments below IP) is cut
  into fragments of at most ``slot_s·rate_bps`` bits, one per slot (what a fragment leaves of its slot is
  idle), and ends when its last fragment ends; the next frame
  starts in the next owned slot.  Stations never wait for each other.
* ``round_robin`` — a token visits the stations in turn, 0, 1, …, n−1, 0, …, from station 0 at t = 0.
  Passing it to the next station costs ``token_s``.  A station holding the token sends its oldest frame
  sent by then (one frame per visit), then passes the token; a station with nothing passes at once.
* ``csma`` — slotted, 1-persistent CSMA with collisions and binary exponential backoff (a simple model of
  Ethernet's): time is cut into slots of ``slot_s``; a frame is *ready* from the first slot boundary at or
  after its send (or its backoff).  At each boundary where the medium is idle, every station whose oldest
  frame is ready transmits it: one alone succeeds and holds the medium until the boundary after its end;
  two or more collide, which costs one slot, and each of them, at its c-th collision, waits
  U{0, …, 2^min(c, 10) − 1} further slots — after ``max_attempts`` attempts the frame is lost (cause
  ``collision``).  Stations are served in index order at a boundary (the draws are in that order).
* ``try_once_discard`` — Walsh, Ye & Bushnell's TOD with *maximum error first*: at each slot boundary
  (``slot_s``) where the medium is idle, of the stations with frames waiting, the one whose port reports
  the largest ``error`` (the loop's sensed tracking error, set by the fleet before it sends) sends every
  frame it has waiting, back to back; every other waiting frame is discarded (cause ``discarded``): it
  tried once.

Every frame ends as one fate (``delivered``, ``lost`` with its cause, or ``in_flight`` until it settles);
:meth:`Medium.timeline` lists per frame its send, start, end and arrival times, queueing (start − sent),
transmission (end − start) and, for csma, its collisions; the line is never busy twice at once
(``check_timeline``).
"""
from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .link import Delivery, FateLedger, checked_send_time

__all__ = ["KINDS", "Medium", "MediumConfig", "MediumPort", "FrameTimeline"]

KINDS = ("shared_fifo", "priority", "tdma", "round_robin", "csma", "try_once_discard")
_SLOTTED = ("tdma", "csma", "try_once_discard")
_BLOCK = 1024


@dataclass(frozen=True)
class MediumConfig:
    """The medium's kind and parameters (module docstring); times in seconds."""

    kind: str = "shared_fifo"
    rate_bps: float | None = None      # None: an infinitely fast line (every transmission takes no time)
    overhead_bytes: int = 28
    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    seed: int = 0
    policy: str = "static"             # priority: "static" | "edf"
    priorities: tuple[int, ...] = ()   # priority/static: per station, lower first (default: station index)
    slot_s: float | None = None        # tdma, csma, try_once_discard
    cycle: tuple[int, ...] = ()        # tdma: the owner of each slot of the cycle (default 0..n-1)
    token_s: float = 0.0               # round_robin: the cost of passing the token
    max_attempts: int = 16             # csma

    def check(self, stations: int) -> None:
        """ValueError naming the field, its value and what is allowed."""
        def bad(name, allowed):
            return ValueError(f"medium.{name} = {getattr(self, name)!r}: {allowed}")
        if self.kind not in KINDS:
            raise bad("kind", f"must be one of {', '.join(KINDS)}")
        if self.rate_bps is not None and not (math.isfinite(self.rate_bps) and self.rate_bps > 0):
            raise bad("rate_bps", "must be a finite number of bit/s > 0 (or absent: an infinitely fast medium)")
        if isinstance(self.overhead_bytes, bool) or not isinstance(self.overhead_bytes, int) or self.overhead_bytes < 0:
            raise bad("overhead_bytes", "must be an integer >= 0")
        for name in ("delay_s", "jitter_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise bad(name, "must be a finite number of seconds >= 0")
        if not 0.0 <= self.loss <= 1.0:
            raise bad("loss", "must be a probability in [0, 1]")
        if stations < 1:
            raise ValueError(f"a medium needs at least one station, got {stations}")
        if self.kind == "priority":
            if self.policy not in ("static", "edf"):
                raise bad("policy", "must be 'static' (a priority per loop) or 'edf' (earliest deadline first)")
            if self.priorities and len(self.priorities) != stations:
                raise bad("priorities", f"must give one priority per loop ({stations}), lower = served first")
        if self.kind in _SLOTTED:
            if self.slot_s is None or not (math.isfinite(self.slot_s) and self.slot_s > 0):
                raise bad("slot_s", f"medium.kind = {self.kind!r} needs a slot length > 0 s")
        if self.kind in ("tdma", "csma", "try_once_discard") and self.rate_bps is None:
            raise bad("rate_bps", f"medium.kind = {self.kind!r} needs a finite rate (slots carry bits)")
        if self.kind == "tdma":
            if self.cycle and any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < stations
                                  for s in self.cycle):
                raise bad("cycle", f"must list slot owners, loop indices 0..{stations - 1}")
            owners = set(self.cycle) if self.cycle else set(range(stations))
            if owners != set(range(stations)):
                missing = sorted(set(range(stations)) - owners)
                raise bad("cycle", f"gives loops {missing} no slot: their frames would wait forever")
            if self.slot_s * self.rate_bps < 8:
                raise bad("slot_s", f"a slot carries {self.slot_s * self.rate_bps:.3g} bits at "
                          f"{self.rate_bps:g} bit/s, less than a byte; lengthen the slots or raise the rate")
        if self.kind == "round_robin" and not (math.isfinite(self.token_s) and self.token_s > 0):
            raise bad("token_s", "round_robin needs a token passing time > 0 s")
        if self.kind == "csma" and (isinstance(self.max_attempts, bool) or not isinstance(self.max_attempts, int)
                                    or self.max_attempts < 1):
            raise bad("max_attempts", "must be an integer >= 1")


@dataclass
class FrameTimeline:
    """One frame's life on the medium (times on the medium's clock; None: not reached)."""

    id: int
    station: int
    port: str
    t_sent: float
    wire_bytes: int
    t_start: float | None = None
    t_end: float | None = None
    t_arrival: float | None = None
    fate: str = "in_flight"            # in_flight | delivered | lost
    cause: str | None = None           # random | collision | discarded
    collisions: list[float] = field(default_factory=list)

    @property
    def queueing_s(self) -> float | None:
        return None if self.t_start is None else self.t_start - self.t_sent

    @property
    def transmission_s(self) -> float | None:
        return None if self.t_start is None else self.t_end - self.t_start


class _Frame:
    __slots__ = ("id", "port", "data", "tag", "t", "wire", "bits", "lost", "jitter", "deadline", "attempts",
                 "ready", "timeline")

    def __init__(self, id_, port, data, tag, t, wire, lost, jitter, deadline, timeline):
        self.id, self.port, self.data, self.tag, self.t = id_, port, data, tag, t
        self.wire, self.bits, self.lost, self.jitter, self.deadline = wire, 8 * wire, lost, jitter, deadline
        self.attempts, self.ready, self.timeline = 0, None, timeline


class Medium:
    """The shared medium of the module docstring: ``port(station, name)`` for each loop's direction."""

    def __init__(self, cfg: MediumConfig, stations: int):
        cfg.check(stations)
        self.cfg, self.stations = cfg, stations
        self._rng = np.random.default_rng(cfg.seed)
        self._u: list[list[float]] = []
        self._u_next = 0
        self._frames: list[FrameTimeline] = []
        self._queues: list[deque[_Frame]] = [deque() for _ in range(stations)]
        self._waiting = 0
        self._t_last_send = -math.inf
        self._horizon = -math.inf
        self._ports: dict[tuple[int, str], MediumPort] = {}
        # the line (shared_fifo, priority, round_robin, csma, tod): free from this time on
        self._free = -math.inf
        self._busy_since, self._busy_bits = -math.inf, 0          # shared_fifo: Link's exact end times
        self._slot_next = [0] * stations                          # tdma: each station's next usable slot
        self._token_station, self._token_t = 0, 0.0               # round_robin: where the token is, when
        self._prio = list(cfg.priorities) if cfg.priorities else list(range(stations))
        cycle = list(cfg.cycle) if cfg.cycle else list(range(stations))
        self._owned = [[j for j, s in enumerate(cycle) if s == st] for st in range(stations)]
        self._cycle_len = len(cycle)
        self.busy_s = 0.0                                         # time the medium carried bits

    # -- ports ------------------------------------------------------------------------------------
    def port(self, station: int, name: str, phase_s: float = 0.0) -> "MediumPort":
        if not 0 <= station < self.stations:
            raise ValueError(f"station {station}: the medium has stations 0..{self.stations - 1}")
        key = (station, name)
        if key not in self._ports:
            self._ports[key] = MediumPort(self, station, name, float(phase_s))
        return self._ports[key]

    # -- sending ----------------------------------------------------------------------------------
    def _draw(self) -> list[float]:
        if self._u_next == len(self._u):
            self._u = self._rng.random((_BLOCK, 2)).tolist()
            self._u_next = 0
        row = self._u[self._u_next]
        self._u_next += 1
        return row

    def send(self, port: "MediumPort", t: float, data: bytes, tag: object) -> _Frame:
        """``data`` from ``port`` at medium time ``t``; ``tag`` is the port's (its id, the sender's tag)."""
        t = self._t_last_send = checked_send_time(t, self._t_last_send, self._horizon,
                                                  "the medium's stations (all of them) must send")
        u = self._draw()
        wire = len(data) + self.cfg.overhead_bytes
        tl = FrameTimeline(len(self._frames), port.station, port.name, t, wire)
        self._frames.append(tl)
        deadline = t + port.deadline_s if port.deadline_s is not None else math.inf
        fr = _Frame(tl.id, port, bytes(data), tag, t, wire, u[0] < self.cfg.loss, u[1], deadline, tl)
        if self.cfg.kind == "shared_fifo":
            self._fifo(fr)
        elif self.cfg.kind == "tdma":
            self._tdma(fr)
        else:
            self._queues[port.station].append(fr)
            self._waiting += 1
        return fr

    def _transmit(self, fr: _Frame, start: float, end: float) -> None:
        """``fr`` on the line over [start, end): its arrival (or its loss in flight) is now known."""
        tl = fr.timeline
        tl.t_start, tl.t_end = start, end
        self.busy_s += self._tx_time(fr.bits)            # tdma: the frame's own time, not the slots between
        fr.port._arrive(fr, end + self.cfg.delay_s + self.cfg.jitter_s * fr.jitter)

    def _drop(self, fr: _Frame, t: float, cause: str) -> None:
        fr.timeline.fate, fr.timeline.cause = "lost", cause
        fr.port._dropped(fr, t)

    def _tx_time(self, bits: int) -> float:
        return 0.0 if self.cfg.rate_bps is None else bits / self.cfg.rate_bps

    # shared_fifo: decided at send (FIFO never depends on a later frame), Link's integer-bit busy periods
    def _fifo(self, fr: _Frame) -> None:
        t, rate = fr.t, self.cfg.rate_bps
        if rate is None:
            self._transmit(fr, t, t)
            return
        if t >= self._free:
            self._busy_since, self._busy_bits = t, 0
        start = max(t, self._free)
        self._busy_bits += fr.bits
        end = self._busy_since + self._busy_bits / rate
        self._free = end
        self._transmit(fr, start, end)

    # tdma: decided at send (a station's slots are its own)
    def _tdma(self, fr: _Frame) -> None:
        slot, st = self.cfg.slot_s, fr.port.station
        owned, n = self._owned[st], self._cycle_len
        per_slot = int(slot * self.cfg.rate_bps)                  # bits a slot carries
        j = max(self._slot_next[st], math.ceil(fr.t / slot - 1e-12))
        remaining, start = fr.bits, None
        while True:
            j = self._next_owned(j, owned, n)
            if start is None:
                start = j * slot
            take = min(remaining, per_slot)
            remaining -= take
            if remaining == 0:
                end = j * slot + take / self.cfg.rate_bps
                break
            j += 1
        self._slot_next[st] = j + 1
        self._transmit(fr, start, end)

    @staticmethod
    def _next_owned(j: int, owned: list[int], n: int) -> int:
        """The first slot index ≥ j whose position in the cycle the station owns."""
        base, pos = divmod(j, n)
        for p in owned:
            if p >= pos:
                return base * n + p
        return (base + 1) * n + owned[0]

    # -- deciding ---------------------------------------------------------------------------------
    def advance(self, t: float) -> None:
        """Make every decision due at or before ``t`` (everything sent by ``t`` must be in)."""
        self._horizon = max(self._horizon, t)
        kind = self.cfg.kind
        if self._waiting == 0 or kind in ("shared_fifo", "tdma"):
            return
        if kind == "priority":
            self._advance_priority(t)
        elif kind == "round_robin":
            self._advance_token(t)
        elif kind == "csma":
            self._advance_csma(t)
        else:
            self._advance_tod(t)

    def next_decision_time(self) -> float | None:
        """When the medium next decides something a later send cannot change (a frame starts, a collision,
        a discard), given what is waiting now; None when nothing waits or every frame was decided at its
        send (shared_fifo, tdma).  The fleet's event loop advances the medium to it in time order."""
        kind = self.cfg.kind
        if self._waiting == 0 or kind in ("shared_fifo", "tdma"):
            return None
        if kind == "priority":
            return max(self._free, self._earliest_waiting())
        if kind == "round_robin":
            n, ts, st0, tau0 = self.stations, self.cfg.token_s, self._token_station, self._token_t
            best = math.inf
            for st, q in enumerate(self._queues):
                if q:
                    tau = tau0 + ((st - st0) % n) * ts
                    if q[0].t > tau:
                        tau += math.ceil((q[0].t - tau) / (n * ts)) * n * ts
                    best = min(best, tau)
            return best
        slot = self.cfg.slot_s
        free_slot = math.ceil(self._free / slot - 1e-12) if math.isfinite(self._free) else 0
        if kind == "csma":
            ready = min(f.ready if f.ready is not None else max(math.ceil(f.t / slot - 1e-12), 0)
                        for f in (q[0] for q in self._queues if q))
            return max(free_slot, ready) * slot
        return max(free_slot, math.ceil(self._earliest_waiting() / slot - 1e-12)) * slot

    def _heads(self, upto: float) -> list[_Frame]:
        """Every waiting frame sent by ``upto``."""
        return [f for q in self._queues for f in q if f.t <= upto]

    def _take(self, fr: _Frame) -> None:
        self._queues[fr.port.station].remove(fr)
        self._waiting -= 1

    def _earliest_waiting(self) -> float:
        return min(q[0].t for q in self._queues if q)

    def _advance_priority(self, t: float) -> None:
        edf = self.cfg.policy == "edf"
        while self._waiting:
            tau = max(self._free, self._earliest_waiting())      # the next decision: line free, a frame there
            if tau > t:
                return
            key = ((lambda f: (f.deadline, f.t, f.id)) if edf else
                   (lambda f: (self._prio[f.port.station], f.t, f.id)))
            fr = min(self._heads(tau), key=key)
            self._take(fr)
            end = tau + self._tx_time(fr.bits)
            self._free = end
            self._transmit(fr, tau, end)

    def _advance_token(self, t: float) -> None:
        n, ts = self.stations, self.cfg.token_s
        while self._waiting:
            st, tau = self._token_station, self._token_t
            first = self._earliest_waiting()
            if first > tau + n * ts:                    # nothing to send for whole cycles: skip them
                skip = math.floor((first - tau) / (n * ts)) - 1
                if skip > 0:
                    tau += skip * n * ts
                    self._token_t = tau
            if tau > t:
                return
            q = self._queues[st]
            if q and q[0].t <= tau:
                fr = q[0]
                self._take(fr)
                end = tau + self._tx_time(fr.bits)
                self._transmit(fr, tau, end)
                tau = end
            self._token_station, self._token_t = (st + 1) % n, tau + ts

    def _advance_csma(self, t: float) -> None:
        slot, cap = self.cfg.slot_s, self.cfg.max_attempts
        while self._waiting:
            heads = [q[0] for q in self._queues if q]
            for f in heads:
                if f.ready is None:
                    f.ready = max(math.ceil(f.t / slot - 1e-12), 0)
            free_slot = math.ceil(self._free / slot - 1e-12) if math.isfinite(self._free) else 0
            sigma = max(free_slot, min(f.ready for f in heads))
            if sigma * slot > t:
                return
            go = [f for f in heads if f.ready <= sigma]
            at = sigma * slot
            if len(go) == 1:
                fr = go[0]
                self._take(fr)
                end = at + self._tx_time(fr.bits)
                self._free = end
                self._transmit(fr, at, end)
                continue
            self._free = at + slot                      # a collision holds the medium for one slot
            self.busy_s += slot
            for fr in sorted(go, key=lambda f: f.port.station):
                fr.attempts += 1
                fr.timeline.collisions.append(at)
                if fr.attempts >= cap:
                    self._take(fr)
                    self._drop(fr, at + slot, "collision")
                    continue
                k = min(fr.attempts, 10)
                fr.ready = sigma + 1 + int(self._rng.integers(0, 2 ** k))

    def _advance_tod(self, t: float) -> None:
        slot = self.cfg.slot_s
        while self._waiting:
            free_slot = math.ceil(self._free / slot - 1e-12) if math.isfinite(self._free) else 0
            sigma = max(free_slot, math.ceil(self._earliest_waiting() / slot - 1e-12))
            at = sigma * slot
            if at > t:
                return
            heads = self._heads(at)
            winner = max(heads, key=lambda f: (f.port.error, -f.port.station)).port.station
            tau = at
            for fr in heads:
                self._take(fr)
                if fr.port.station == winner:
                    end = tau + self._tx_time(fr.bits)
                    self._transmit(fr, tau, end)
                    tau = end
                else:
                    self._drop(fr, at, "discarded")
            self._free = tau

    # -- reports ----------------------------------------------------------------------------------
    def timeline(self) -> list[FrameTimeline]:
        return self._frames

    def check_timeline(self) -> list[str]:
        """What breaks the rules every medium keeps: one fate per frame, never two frames on the line at
        once (tdma: in one slot), nothing starting before it was sent."""
        problems = []
        if self.cfg.kind == "tdma":          # a frame spans several slots: each of them its station's own
            slot = self.cfg.slot_s
            for f in self._frames:
                j = round(f.t_start / slot)
                if j % self._cycle_len not in self._owned[f.station]:
                    problems.append(f"frame {f.id} of loop {f.station} starts in slot {j}, not one of its own")
        elif self.cfg.rate_bps is not None:
            spans = sorted((f.t_start, f.t_end, f.id) for f in self._frames if f.t_start is not None)
            for (s0, e0, i0), (s1, e1, i1) in zip(spans, spans[1:]):
                if s1 < e0 - 1e-12:
                    problems.append(f"frames {i0} and {i1} on the line at once ({s0:.9g}-{e0:.9g}, "
                                    f"{s1:.9g}-{e1:.9g})")
        for f in self._frames:
            if f.t_start is not None and f.t_start < f.t_sent - 1e-12:
                problems.append(f"frame {f.id} starts at {f.t_start} before it was sent at {f.t_sent}")
            if f.fate not in ("in_flight", "delivered", "lost"):
                problems.append(f"frame {f.id} has fate {f.fate!r}")
        return problems

    def utilisation(self, t_end: float) -> float:
        """The share of [0, t_end] the medium carried bits (or collisions)."""
        return self.busy_s / t_end if t_end > 0 else math.nan


class _Cfg:
    """What a NetworkChannel reads of its link's configuration."""

    def __init__(self, overhead_bytes: int):
        self.overhead_bytes = overhead_bytes


class MediumPort(FateLedger):
    """One station's one direction on the medium, in the station's own time (medium time − phase), with the
    interface of ``channel.link.Link`` that ``NetworkChannel`` uses (the same ``FateLedger``; a frame the
    medium dropped, by a collision or a discard, is counted as ``lost_queue``).  ``error``
    (try_once_discard) and ``deadline_s`` (priority/edf) are set by the fleet; ids count this port's frames
    from 0."""

    def __init__(self, medium: Medium, station: int, name: str, phase_s: float):
        super().__init__()                             # its event heap: (arrival, id, Delivery | cause)
        self.medium, self.station, self.name, self.phase_s = medium, station, name, phase_s
        self.cfg = _Cfg(medium.cfg.overhead_bytes)
        self.error = 0.0
        self.deadline_s: float | None = None
        self._local: list[_Frame] = []                 # by port id
        self._sent_local: list[float] = []
        self._floor = -math.inf

    def send(self, t: float, datagram: bytes, tag: object = None) -> int:
        fr_id = self._new_id()                         # = len(self._local): the port's frames, numbered
        self._sent_local.append(float(t))              # before the medium decides: _arrive reads it
        self._counts["sent"] += 1
        self._counts["in_flight"] += 1
        self._local.append(self.medium.send(self, self.phase_s + float(t), datagram, (fr_id, tag)))
        return fr_id

    def _local_time(self, fr: _Frame, t_medium: float) -> float:
        """Medium time → this port's time, exact for the send instant itself (zero delay stays at kT)."""
        return self._sent_local[fr.tag[0]] + (t_medium - fr.t)

    def _arrive(self, fr: _Frame, arrival: float) -> None:
        self._counts["bytes_on_wire"] += fr.wire
        arrival = max(arrival, self._floor)
        self._floor = arrival
        fr.timeline.t_arrival = arrival
        fr_id, tag = fr.tag
        local = self._local_time(fr, arrival)
        if fr.lost:
            heapq.heappush(self._events, (local, fr_id, "random"))
        else:
            heapq.heappush(self._events, (local, fr_id, Delivery(fr_id, self._sent_local[fr_id], local, fr.data,
                                                                  False, False, tag)))
        fr.data = None                # the delivery holds the bytes: what stays per frame is its accounting

    def _dropped(self, fr: _Frame, t: float) -> None:
        heapq.heappush(self._events, (self._local_time(fr, t), fr.tag[0], fr.timeline.cause))
        fr.data = None

    def deliver_until(self, t: float) -> list[Delivery]:
        """Copies arriving by ``t`` (this port's time), in arrival order; losses settle at their moment."""
        self.medium.advance(self.phase_s + float(t))
        out = []
        while self._events and self._events[0][0] <= t:
            _, id_, ev = heapq.heappop(self._events)
            self._counts["in_flight"] -= 1
            if isinstance(ev, Delivery):
                self._set_fate(id_, "delivered")
                self._counts["delivered"] += 1
                self._local[id_].timeline.fate = "delivered"
                out.append(ev)
            else:
                self._set_fate(id_, "lost", ev)
                self._local[id_].timeline.fate, self._local[id_].timeline.cause = "lost", ev
                self._counts["lost_random" if ev == "random" else "lost_queue"] += 1
        return out
