"""The link model in wall-clock time between two UDP sockets on loopback (hardware-in-the-loop style).

Datagrams received on ``listen`` go through a :class:`channel.link.Link` and are sent on to ``to`` at their
arrival times. With ``m`` = ``time.monotonic()`` and ``m0`` its value when the loop starts::

    t_link  = (m - m0) * time_scale                link (simulated) time of a receive
    m_fwd   = m0 + t_arrival / time_scale          wall-clock time the datagram is forwarded

so ``time_scale=100`` runs the link 100x faster than the wall clock: delays are divided by 100 and the
wall-clock rate is ``100 * rate_bps``. The loop waits in a selector until the next arrival or a datagram,
whichever is first (at most ``POLL_S``, so a stop request is seen promptly). Datagrams still in flight
when the forwarder closes are discarded (they stay ``in_flight`` in the ledger). Only IPv4 loopback
addresses are accepted.

Hostile traffic: any process on 127.0.0.1 can send to the listen port, so every datagram read is treated
as untrusted:

* ``accept_from=(host, port)`` drops, before the link, datagrams whose source is not exactly that address
  (counted ``foreign``). It is a filter, not authentication: whoever can send from that address passes.
* ``max_held_bytes`` bounds what the forwarder holds: datagrams entered into the link and not yet
  forwarded or settled lost. Each is charged ``len + HELD_OVERHEAD_BYTES`` (so empty datagrams are not
  free); one that would take the total past the bound is dropped before the link (``dropped_full``).
  An id is held until its last copy is out: a delivered original of a link that duplicates stays held
  until the time its copy would arrive. A lost datagram is released when its fate settles and every
  earlier id has settled, so behind a datagram held back for reordering it may be released late (this
  only over-counts). ``None`` disables the bound.
* ``_receive`` reads at most ``MAX_BATCH`` datagrams before forwarding what is due, so a flood delays a
  due datagram by at most one batch. A flood can still fill the kernel's socket buffer, which then drops
  datagrams (genuine ones too) before the forwarder sees them.

Counters (``ForwarderStats``): ``read = received + foreign + dropped_full``; ``received == link.sent``;
the link's ledger balances (``link.balanced``); ``held_bytes <= max_held_bytes_seen <= max_held_bytes``
(when bounded). ``ForwarderStats.balanced`` checks the first three.

CLI::

    python -m channel.udp_forwarder --listen 127.0.0.1:14550 --to 127.0.0.1:14551 \\
        --rate-bps 20000 --loss 0.1 --delay 0.05 --seed 1 [--duration 30] \\
        [--accept-from 127.0.0.1:40000] [--max-held-bytes 4194304|none]
"""
from __future__ import annotations

import argparse
import errno
import math
import selectors
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

from channel.address import loopback, parse_address
from channel.link import Link, LinkConfig, LinkStats

__all__ = ["DEFAULT_MAX_HELD_BYTES", "HELD_OVERHEAD_BYTES", "MAX_BATCH", "ForwarderStats", "PortInUseError",
           "UdpForwarder", "bind_listen", "main", "parse_address"]

POLL_S = 0.05  # longest selector wait: bounds how late a stop request is noticed
MAX_DATAGRAM = 65535
# Datagrams read per loop pass before due forwards are sent: ~64 x 10 us, well under a millisecond of work.
MAX_BATCH = 64
# Bookkeeping charged per held datagram on top of its payload: the link's heap entry, Delivery and event
# objects plus this forwarder's entry measure ~430 bytes (~720 for a duplicated one) with tracemalloc.
HELD_OVERHEAD_BYTES = 512
# 4 MiB: ~5300 MAVLink frames of the maximum 280 bytes, i.e. 20x the default Linux socket receive buffer
# (208 KiB) and far above what genuine traffic holds (rate x delay: a 1 Mbit/s stream through 10 s of delay
# holds ~1.3 MB), while a flood costs at most a few MB per forwarder (~6 MB in the worst, duplicated case).
DEFAULT_MAX_HELD_BYTES = 4 * 1024 * 1024


class PortInUseError(OSError):
    """The listen port is already bound by another socket."""


@dataclass(frozen=True)
class ForwarderStats:
    """Counters; ``read == received + foreign + dropped_full`` and ``received == link.sent`` always."""

    received: int  # datagrams that entered the link (= link.sent)
    forwarded: int  # datagram copies sent to the destination (delivered + duplicated)
    send_errors: int  # copies the OS refused to send
    max_late_s: float  # worst wall-clock lateness of a forward behind its scheduled time
    link: LinkStats
    read: int = 0  # datagrams read from the listen socket
    foreign: int = 0  # read but dropped: source is not accept_from
    dropped_full: int = 0  # read but dropped: entering the link would exceed max_held_bytes
    held_bytes: int = 0  # charged bytes held now (payload + HELD_OVERHEAD_BYTES per held datagram)
    max_held_bytes_seen: int = 0  # the most ever held

    @property
    def balanced(self) -> bool:
        """Every datagram read is accounted for, and so is every one the link was given."""
        return (self.read == self.received + self.foreign + self.dropped_full
                and self.received == self.link.sent and self.link.balanced)


def _loopback(host: str, what: str) -> str:
    return loopback(host, what, "the forwarder")


def bind_listen(listen: tuple[str, int], what: str | None = None, blocking: bool = False) -> socket.socket:
    """A UDP socket bound to ``listen`` (non-blocking unless ``blocking``); a port in use raises
    ``PortInUseError`` saying what to do, any other failure an OSError; both name ``what`` (the key or
    role the address is for) when given."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    who = f"{what}: " if what else ""
    try:
        sock.bind(listen)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise PortInUseError(
                errno.EADDRINUSE,
                f"{who}UDP port {listen[1]} on {listen[0]} is already in use: stop the program holding it "
                "(another cosim node, forwarder, mavproxy or ground station), choose another port, or pass "
                "port 0 for an ephemeral one") from None
        if what is None:
            raise
        raise OSError(exc.errno, f"{who}cannot bind UDP {listen[0]}:{listen[1]}: {exc.strerror}") from None
    sock.setblocking(blocking)
    return sock


class UdpForwarder:
    """Receive on ``listen``, pass through a Link run in wall-clock time, forward to ``to``.

    The listen socket is bound in the constructor (port 0 = ephemeral; see ``address``). Use ``start()``
    for a background thread, or call ``run(stop_event)`` in a thread of your own; ``close()`` stops either.
    ``max_held_bytes`` and ``accept_from`` defend against hostile traffic (see the module docstring).
    """

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], cfg: LinkConfig | None = None,
                 time_scale: float = 1.0, *, max_held_bytes: int | None = DEFAULT_MAX_HELD_BYTES,
                 accept_from: tuple[str, int] | None = None):
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale={time_scale!r} must be > 0 (link seconds per wall-clock second)")
        if max_held_bytes is not None and (isinstance(max_held_bytes, bool) or not isinstance(max_held_bytes, int)
                                           or max_held_bytes <= 0):
            raise ValueError(f"max_held_bytes={max_held_bytes!r} must be an integer > 0, or None for no bound")
        if accept_from is not None:
            host, port = accept_from
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port <= 65535:
                raise ValueError(f"accept_from port {port!r} must be an integer in 1..65535")
            accept_from = (_loopback(host, "accept-from"), port)
        self.max_held_bytes = max_held_bytes
        self.accept_from = accept_from
        listen = (_loopback(listen[0], "listen"), listen[1])
        self._to = (_loopback(to[0], "destination"), to[1])
        self.time_scale = float(time_scale)
        self.link = Link(cfg)
        self._rx = bind_listen(listen)
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._tx.bind((self._to[0], 0))  # a fixed source address, so the receiver can accept only it
        self._lock = threading.Lock()  # the link and counters are shared with stats readers
        self._stop = threading.Event()
        self._done = threading.Event()
        self._done.set()  # not running
        self._thread: threading.Thread | None = None
        self._m0 = 0.0
        self._received = self._forwarded = self._send_errors = 0
        self._read = self._foreign = self._dropped_full = 0
        self._max_late = 0.0
        # Held-bytes ledger (see the module docstring): charge per held id; delivered originals whose copy
        # may still come, as (copy arrival time, id) in arrival order; the lowest id whose fate is unsettled.
        self._held: dict[int, int] = {}
        self._held_bytes = self._max_held_seen = 0
        self._copy_due: deque[tuple[float, int]] = deque()
        self._unsettled = 0

    @property
    def address(self) -> tuple[str, int]:
        """The bound listen (host, port)."""
        return self._rx.getsockname()

    @property
    def source_address(self) -> tuple[str, int]:
        """The (host, port) forwarded datagrams come from (a receiver's peer address)."""
        return self._tx.getsockname()

    @property
    def thread(self) -> threading.Thread | None:
        return self._thread

    def start(self) -> UdpForwarder:
        """Run the loop in a daemon thread; returns self (so ``with UdpForwarder(...).start() as f:``)."""
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="udp-forwarder", daemon=True)
        self._done.clear()  # before the thread starts, so an immediate close() waits for it
        self._thread.start()
        return self

    def run(self, stop_event: threading.Event) -> None:
        """Forward until ``stop_event`` (or ``close()``) is set."""
        self._done.clear()
        self._m0 = time.monotonic()
        try:
            with selectors.DefaultSelector() as sel:
                sel.register(self._rx, selectors.EVENT_READ)
                while not (stop_event.is_set() or self._stop.is_set()):
                    if sel.select(self._wait_s()):
                        self._receive()
                    self._forward_due()
        finally:
            self._done.set()

    def _link_now(self) -> float:
        return (time.monotonic() - self._m0) * self.time_scale

    def _wait_s(self) -> float:
        with self._lock:
            t_next = self.link.next_event_time()
        if t_next is None:
            return POLL_S
        return min(POLL_S, max(0.0, self._m0 + t_next / self.time_scale - time.monotonic()))

    def _receive(self) -> None:
        accept, bound, link = self.accept_from, self.max_held_bytes, self.link
        for _ in range(MAX_BATCH):  # bounded, so a flood cannot hold up due forwards
            try:
                data, source = self._rx.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            cost = len(data) + HELD_OVERHEAD_BYTES
            with self._lock:
                self._read += 1
                if accept is not None and source != accept:
                    self._foreign += 1
                elif bound is not None and self._held_bytes + cost > bound:
                    self._dropped_full += 1
                else:
                    id_ = link.send(self._link_now(), data)
                    self._received += 1
                    if link.fate(id_).state == "in_flight":  # not tail-dropped by the link's queue at once
                        self._held[id_] = cost
                        self._held_bytes += cost
                        self._max_held_seen = max(self._max_held_seen, self._held_bytes)

    def _release(self, id_: int) -> None:
        self._held_bytes -= self._held.pop(id_, 0)

    def _settle_held(self, due: list, now: float) -> None:
        """Release held ids the link has let go of by ``now``; amortised O(1) per datagram."""
        cfg = self.link.cfg
        for d in due:
            if d.duplicate:
                continue  # released with its original below, at the copy's arrival time
            if cfg.duplicate > 0:  # the copy, if any, arrives at exactly this time (channel.link)
                self._copy_due.append((d.t_arrival + cfg.duplicate_delay_s, d.id))
            else:
                self._release(d.id)
        while self._copy_due and self._copy_due[0][0] <= now:
            self._release(self._copy_due.popleft()[1])
        # Lost datagrams produce no Delivery: find them by walking the ids in order up to the first one
        # still in flight (ids 0..received-1 are exactly those given to the link).
        while self._unsettled < self._received:
            state = self.link.fate(self._unsettled).state
            if state == "in_flight":
                break
            if state == "lost":
                self._release(self._unsettled)
            self._unsettled += 1

    def _forward_due(self) -> None:
        with self._lock:
            now = self._link_now()
            due = self.link.deliver_until(now)
            self._settle_held(due, now)
        for d in due:
            try:
                self._tx.sendto(d.data, self._to)
                sent = True
            except OSError:  # e.g. ENOBUFS; a forwarder must not die on one bad send
                sent = False
            late = time.monotonic() - (self._m0 + d.t_arrival / self.time_scale)
            with self._lock:
                self._forwarded += sent
                self._send_errors += not sent
                self._max_late = max(self._max_late, late)

    @property
    def stats(self) -> ForwarderStats:
        with self._lock:
            return ForwarderStats(self._received, self._forwarded, self._send_errors, self._max_late,
                                  self.link.stats, read=self._read, foreign=self._foreign,
                                  dropped_full=self._dropped_full, held_bytes=self._held_bytes,
                                  max_held_bytes_seen=self._max_held_seen)

    def close(self, timeout: float = 1.0) -> None:
        """Stop the loop (waiting up to ``timeout`` s for it to exit) and close both sockets."""
        self._stop.set()
        if not self._done.wait(timeout):
            raise TimeoutError(f"udp forwarder loop did not stop within {timeout} s")
        if self._thread is not None:
            self._thread.join(timeout)
        self._rx.close()
        self._tx.close()

    def __enter__(self) -> UdpForwarder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _print_stats(s: ForwarderStats) -> None:
    ls = s.link
    print(f"read {s.read}  received {s.received}  foreign {s.foreign}  dropped_full {s.dropped_full}  "
          f"forwarded {s.forwarded}  send_errors {s.send_errors}  max_late {s.max_late_s * 1e3:.2f} ms")
    print(f"held_bytes {s.held_bytes}  max_held_bytes_seen {s.max_held_bytes_seen}")
    print(f"link: sent {ls.sent}  delivered {ls.delivered}  lost {ls.lost} "
          f"(random {ls.lost_random}, burst {ls.lost_burst}, queue {ls.lost_queue})  in_flight {ls.in_flight}  "
          f"duplicated {ls.duplicated}  reordered {ls.reordered}  corrupted {ls.corrupted}  "
          f"bits_on_wire {ls.bits_on_wire}")


def _held_bound(text: str) -> int | None:
    if text.lower() == "none":
        return None
    if not text.isdigit() or int(text) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer number of bytes > 0, or 'none'")
    return int(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m channel.udp_forwarder", description=__doc__.split("\n")[0])
    p.add_argument("--listen", required=True, help="HOST:PORT to receive on (loopback; port 0 = ephemeral)")
    p.add_argument("--to", required=True, help="HOST:PORT to forward to (loopback)")
    p.add_argument("--rate-bps", type=float, default=None, help="line rate incl. headers (default: infinite)")
    p.add_argument("--overhead-bytes", type=int, default=28, help="header bytes per datagram (default 28)")
    p.add_argument("--queue-bytes", type=int, default=None, help="transmit queue bound (default: unbounded)")
    p.add_argument("--delay", type=float, default=0.0, help="propagation delay, s")
    p.add_argument("--jitter", type=float, default=0.0, help="uniform extra delay in [0, JITTER), s")
    p.add_argument("--loss", type=float, default=0.0, help="loss probability (good state if --burst)")
    p.add_argument("--burst", type=float, nargs=2, metavar=("P_GB", "P_BG"), default=None,
                   help="Gilbert-Elliott transition probabilities good->bad, bad->good")
    p.add_argument("--loss-bad", type=float, default=1.0, help="loss probability in the bad state")
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument("--duplicate-delay", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--reorder-delay", type=float, default=0.0)
    p.add_argument("--corrupt", type=float, default=0.0, help="probability of one flipped bit per datagram")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-scale", type=float, default=1.0, help="link seconds per wall-clock second")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--max-held-bytes", type=_held_bound, default=DEFAULT_MAX_HELD_BYTES,
                   help=f"bound on bytes held in the link, 'none' = unbounded (default {DEFAULT_MAX_HELD_BYTES})")
    p.add_argument("--accept-from", default=None, metavar="HOST:PORT",
                   help="forward only datagrams from this source address (default: any)")
    a = p.parse_args(argv)
    try:
        cfg = LinkConfig(rate_bps=a.rate_bps, overhead_bytes=a.overhead_bytes, queue_bytes=a.queue_bytes,
                         delay_s=a.delay, jitter_s=a.jitter, loss=a.loss,
                         burst=tuple(a.burst) if a.burst else None, loss_bad=a.loss_bad,
                         duplicate=a.duplicate, duplicate_delay_s=a.duplicate_delay, reorder=a.reorder,
                         reorder_delay_s=a.reorder_delay, corrupt=a.corrupt, seed=a.seed)
        accept = parse_address(a.accept_from) if a.accept_from is not None else None
        fwd = UdpForwarder(parse_address(a.listen), parse_address(a.to), cfg, time_scale=a.time_scale,
                           max_held_bytes=a.max_held_bytes, accept_from=accept)
    except (ValueError, OSError) as exc:
        print(f"udp_forwarder: error: {exc}", file=sys.stderr)
        return 2
    try:
        fwd.start()
        host, port = fwd.address
        print(f"forwarding {host}:{port} -> {a.to} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        fwd.thread.join(a.duration)  # interruptible by Ctrl-C
    except KeyboardInterrupt:
        pass
    finally:
        fwd.close()
        _print_stats(fwd.stats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
