"""A shared medium (``channel.medium.Medium``) in wall-clock time between UDP sockets on loopback: every
frame of every loop, both directions, crosses one forwarder that applies the medium's rules.

Each station (loop) ``i`` has two directions, ``"state"`` (plant → controller) and ``"control"``
(controller → plant).  For each the forwarder binds a listen socket that accepts datagrams only from that
direction's sender (``accept_from``; anything else is counted ``foreign``) and a send socket of its own, so
the receiver can accept only that source.  Which socket a datagram came in on says whose frame it is; the
bytes are never parsed.  With ``m`` = ``time.monotonic()`` and ``m0`` the medium's origin (``start(m0)``)::

    t_medium = (m - m0) * time_scale            when a datagram is handed to its port
    m_fwd    = m0 + t_arrival / time_scale      when it is sent on

Each pass of the loop reads what is waiting on every socket (at most ``MAX_BATCH`` per socket), hands it to
the medium at one ``t_medium`` (sends first: the medium decides at t only after everything sent by t), then
delivers every port's arrivals due by then; it sleeps until the medium's next decision, the next arrival or a
datagram, whichever is first (at most ``POLL_S``).  The ports run at phase 0: the medium's clock is the
fleet's, and each loop's nodes start their periods at their own phase on it.

Hostile traffic, as ``channel.udp_forwarder``: ``accept_from`` per socket, and ``max_held_bytes`` bounds
what the whole medium holds (each datagram charged ``len + HELD_OVERHEAD_BYTES`` from its send until it is
delivered or settled lost; one that would pass the bound is dropped before the medium, ``dropped_full``).

Counters (``stats``): per station and direction ``read = received + foreign + dropped_full`` and
``received == port.stats.sent``; the medium's ``timeline()`` holds every frame's life.
"""
from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from dataclasses import asdict, dataclass, field

from channel.address import loopback
from channel.medium import Medium, MediumConfig, MediumPort
from channel.udp_forwarder import (DEFAULT_MAX_HELD_BYTES, HELD_OVERHEAD_BYTES, MAX_BATCH, MAX_DATAGRAM, POLL_S,
                                   bind_listen)

__all__ = ["DIRECTIONS", "DirectionStats", "MediumForwarder", "Station"]

DIRECTIONS = ("state", "control")


@dataclass(frozen=True)
class Station:
    """One loop's addresses: who sends each direction (``*_from``) and where it goes (``*_to``); the
    ports' deadlines for ``priority`` with ``policy = "edf"``."""

    state_from: tuple[str, int]
    state_to: tuple[str, int]
    control_from: tuple[str, int]
    control_to: tuple[str, int]
    state_deadline_s: float | None = None
    control_deadline_s: float | None = None


@dataclass
class DirectionStats:
    read: int = 0             # datagrams read on this direction's listen socket
    received: int = 0         # handed to the medium (= its port's sent)
    foreign: int = 0          # read but not from this direction's sender
    dropped_full: int = 0     # read but the medium held max_held_bytes already
    forwarded: int = 0
    send_errors: int = 0
    max_late_s: float = 0.0   # worst wall-clock lateness of a forward behind its scheduled time
    port: dict = field(default_factory=dict)    # the port's FateLedger stats (sent, delivered, lost, in_flight)


class _Direction:
    def __init__(self, port: MediumPort, listen: socket.socket, tx: socket.socket, sender: tuple[str, int],
                 to: tuple[str, int]):
        self.port, self.listen, self.tx, self.sender, self.to = port, listen, tx, sender, to
        self.stats = DirectionStats()
        self.held: dict[int, int] = {}
        self.unsettled = 0


class MediumForwarder:
    """The medium of ``cfg`` between the ``stations``' sockets (module docstring).  Listen sockets are bound
    in the constructor (``address(i, direction)``, ``source_address(i, direction)``); ``start(m0)`` runs the
    loop in a daemon thread with the medium's origin at ``m0`` (``time.monotonic()`` seconds); ``close()``
    stops it and closes every socket."""

    def __init__(self, cfg: MediumConfig, stations: list[Station], time_scale: float = 1.0, *,
                 max_held_bytes: int | None = DEFAULT_MAX_HELD_BYTES):
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale={time_scale!r} must be > 0 (medium seconds per wall-clock second)")
        if cfg.kind == "try_once_discard":
            raise ValueError("medium.kind = 'try_once_discard' decides by each loop's sensed error, which a "
                             "forwarder that does not read the frames cannot see; use it in `cosim fleet`")
        self.medium = Medium(cfg, len(stations))
        self.time_scale, self.max_held_bytes = float(time_scale), max_held_bytes
        self._dirs: list[_Direction] = []
        self._socks: list[socket.socket] = []
        try:
            for i, st in enumerate(stations):
                for name in DIRECTIONS:
                    sender, to = getattr(st, f"{name}_from"), getattr(st, f"{name}_to")
                    sender = (loopback(sender[0], f"station {i}'s {name} sender", "the medium forwarder"), sender[1])
                    to = (loopback(to[0], f"station {i}'s {name} destination", "the medium forwarder"), to[1])
                    listen = bind_listen(("127.0.0.1", 0))
                    self._socks.append(listen)
                    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    self._socks.append(tx)
                    tx.bind((to[0], 0))
                    port = self.medium.port(i, name)
                    port.deadline_s = getattr(st, f"{name}_deadline_s")
                    self._dirs.append(_Direction(port, listen, tx, sender, to))
        except BaseException:
            self._close_sockets()
            raise
        self._by_fd = {d.listen.fileno(): d for d in self._dirs}
        self._held_bytes = self._max_held_seen = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._m0 = 0.0
        self._t_last = -math.inf
        self.error: str | None = None

    def _dir(self, i: int, direction: str) -> _Direction:
        return self._dirs[2 * i + DIRECTIONS.index(direction)]

    def address(self, i: int, direction: str) -> tuple[str, int]:
        """Where station ``i``'s ``direction`` frames are sent to (the forwarder's listen socket)."""
        return self._dir(i, direction).listen.getsockname()

    def source_address(self, i: int, direction: str) -> tuple[str, int]:
        """Where station ``i``'s forwarded ``direction`` frames come from (the receiver's peer)."""
        return self._dir(i, direction).tx.getsockname()

    def start(self, m0: float) -> "MediumForwarder":
        self._m0 = float(m0)
        self._thread = threading.Thread(target=self._run, name="medium-forwarder", daemon=True)
        self._thread.start()
        return self

    # -- the loop
    def _now(self) -> float:
        """Medium time now, strictly after the previous pass (sends never fall before a decided horizon)."""
        t = max((time.monotonic() - self._m0) * self.time_scale, 0.0)
        self._t_last = t if t > self._t_last else math.nextafter(self._t_last, math.inf)
        return self._t_last

    def _wait_s(self) -> float:
        nxt = [t for t in [self.medium.next_decision_time(), *(d.port.next_event_time() for d in self._dirs)]
               if t is not None]
        if not nxt:
            return POLL_S
        return min(POLL_S, max(0.0, self._m0 + min(nxt) / self.time_scale - time.monotonic()))

    def _run(self) -> None:
        try:
            with selectors.DefaultSelector() as sel:
                for d in self._dirs:
                    sel.register(d.listen, selectors.EVENT_READ)
                while not self._stop.is_set():
                    ready = sel.select(self._wait_s())
                    with self._lock:
                        now = self._now()
                        for key, _ in ready:
                            self._receive(self._by_fd[key.fd], now)
                        due = [(d, d.port.deliver_until(now)) for d in self._dirs]
                        for d, _ in due:
                            self._settle(d)
                    for d, deliveries in due:
                        self._forward(d, deliveries)
        except Exception as err:                    # reported by close(); the nodes see silence, not a hang
            self.error = f"{type(err).__name__}: {err}"

    def _receive(self, d: _Direction, now: float) -> None:
        s, bound = d.stats, self.max_held_bytes
        for _ in range(MAX_BATCH):
            try:
                data, source = d.listen.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            s.read += 1
            cost = len(data) + HELD_OVERHEAD_BYTES
            if source != d.sender:
                s.foreign += 1
            elif bound is not None and self._held_bytes + cost > bound:
                s.dropped_full += 1
            else:
                id_ = d.port.send(now, data)
                s.received += 1
                d.held[id_] = cost
                self._held_bytes += cost
                self._max_held_seen = max(self._max_held_seen, self._held_bytes)

    def _settle(self, d: _Direction) -> None:
        """Release what the port let go of: ids in order up to the first still in flight."""
        while d.unsettled < d.stats.received and d.port.fate(d.unsettled).state != "in_flight":
            self._held_bytes -= d.held.pop(d.unsettled, 0)
            d.unsettled += 1

    def _forward(self, d: _Direction, deliveries: list) -> None:
        for dv in deliveries:
            try:
                d.tx.sendto(dv.data, d.to)
                sent = True
            except OSError:                          # e.g. ENOBUFS: one bad send must not stop the medium
                sent = False
            late = time.monotonic() - (self._m0 + dv.t_arrival / self.time_scale)
            with self._lock:
                d.stats.forwarded += sent
                d.stats.send_errors += not sent
                d.stats.max_late_s = max(d.stats.max_late_s, late)

    # -- accounts and the end
    def stats(self, i: int, direction: str) -> DirectionStats:
        with self._lock:
            d = self._dir(i, direction)
            s = d.stats
            return DirectionStats(s.read, s.received, s.foreign, s.dropped_full, s.forwarded, s.send_errors,
                                  s.max_late_s, {**asdict(d.port.stats), "lost": d.port.stats.lost})

    @property
    def held_bytes(self) -> tuple[int, int]:
        """(held now, the most ever held)."""
        with self._lock:
            return self._held_bytes, self._max_held_seen

    def _close_sockets(self) -> None:
        for s in self._socks:
            s.close()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the loop and close every socket; frames still on the medium stay in flight."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise TimeoutError(f"the medium forwarder did not stop within {timeout} s")
        self._close_sockets()
