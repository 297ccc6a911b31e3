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

CLI::

    python -m channel.udp_forwarder --listen 127.0.0.1:14550 --to 127.0.0.1:14551 \\
        --rate-bps 20000 --loss 0.1 --delay 0.05 --seed 1 [--duration 30]
"""
from __future__ import annotations

import argparse
import errno
import ipaddress
import math
import selectors
import socket
import sys
import threading
import time
from dataclasses import dataclass

from channel.link import Link, LinkConfig, LinkStats

__all__ = ["ForwarderStats", "PortInUseError", "UdpForwarder", "main", "parse_address"]

POLL_S = 0.05  # longest selector wait: bounds how late a stop request is noticed
MAX_DATAGRAM = 65535


class PortInUseError(OSError):
    """The listen port is already bound by another socket."""


@dataclass(frozen=True)
class ForwarderStats:
    received: int  # datagrams read from the listen socket (= link.sent)
    forwarded: int  # datagram copies sent to the destination (delivered + duplicated)
    send_errors: int  # copies the OS refused to send
    max_late_s: float  # worst wall-clock lateness of a forward behind its scheduled time
    link: LinkStats


def _loopback(host: str, what: str) -> str:
    host = "127.0.0.1" if host == "localhost" else host
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        addr = None
    if not (isinstance(addr, ipaddress.IPv4Address) and addr.is_loopback):
        raise ValueError(f"{what} address {host!r} is not IPv4 loopback: the forwarder only uses 127.0.0.1 "
                         "(give e.g. 127.0.0.1:14550)")
    return host


def parse_address(text: str) -> tuple[str, int]:
    """``"127.0.0.1:14550"`` -> ``("127.0.0.1", 14550)``."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"address {text!r} must be HOST:PORT with PORT in 0..65535, e.g. 127.0.0.1:14550")
    return host, int(port)


class UdpForwarder:
    """Receive on ``listen``, pass through a Link run in wall-clock time, forward to ``to``.

    The listen socket is bound in the constructor (port 0 = ephemeral; see ``address``). Use ``start()``
    for a background thread, or call ``run(stop_event)`` in a thread of your own; ``close()`` stops either.
    """

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], cfg: LinkConfig | None = None,
                 time_scale: float = 1.0):
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale={time_scale!r} must be > 0 (link seconds per wall-clock second)")
        listen = (_loopback(listen[0], "listen"), listen[1])
        self._to = (_loopback(to[0], "destination"), to[1])
        self.time_scale = float(time_scale)
        self.link = Link(cfg)
        self._rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._rx.bind(listen)
        except OSError as exc:
            self._rx.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(
                    errno.EADDRINUSE,
                    f"UDP port {listen[1]} on {listen[0]} is already in use: stop the program holding it "
                    "(another forwarder, mavproxy, a ground station), choose another port, or pass port 0 "
                    "for an ephemeral one") from None
            raise
        self._rx.setblocking(False)
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()  # the link and counters are shared with stats readers
        self._stop = threading.Event()
        self._done = threading.Event()
        self._done.set()  # not running
        self._thread: threading.Thread | None = None
        self._m0 = 0.0
        self._received = self._forwarded = self._send_errors = 0
        self._max_late = 0.0

    @property
    def address(self) -> tuple[str, int]:
        """The bound listen (host, port)."""
        return self._rx.getsockname()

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
        while True:  # drain everything queued in the socket buffer
            try:
                data = self._rx.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            with self._lock:
                self.link.send(self._link_now(), data)
                self._received += 1

    def _forward_due(self) -> None:
        with self._lock:
            due = self.link.deliver_until(self._link_now())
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
                                  self.link.stats)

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
    print(f"received {s.received}  forwarded {s.forwarded}  send_errors {s.send_errors}  "
          f"max_late {s.max_late_s * 1e3:.2f} ms")
    print(f"link: sent {ls.sent}  delivered {ls.delivered}  lost {ls.lost} "
          f"(random {ls.lost_random}, burst {ls.lost_burst}, queue {ls.lost_queue})  in_flight {ls.in_flight}  "
          f"duplicated {ls.duplicated}  reordered {ls.reordered}  corrupted {ls.corrupted}  "
          f"bits_on_wire {ls.bits_on_wire}")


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
    a = p.parse_args(argv)
    try:
        cfg = LinkConfig(rate_bps=a.rate_bps, overhead_bytes=a.overhead_bytes, queue_bytes=a.queue_bytes,
                         delay_s=a.delay, jitter_s=a.jitter, loss=a.loss,
                         burst=tuple(a.burst) if a.burst else None, loss_bad=a.loss_bad,
                         duplicate=a.duplicate, duplicate_delay_s=a.duplicate_delay, reorder=a.reorder,
                         reorder_delay_s=a.reorder_delay, corrupt=a.corrupt, seed=a.seed)
        fwd = UdpForwarder(parse_address(a.listen), parse_address(a.to), cfg, time_scale=a.time_scale)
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
