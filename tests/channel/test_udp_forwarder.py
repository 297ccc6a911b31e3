"""Tests of the wall-clock UDP forwarder (channel.udp_forwarder) on 127.0.0.1 with ephemeral ports."""
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path

import pytest

from channel.link import Link, LinkConfig
from channel.udp_forwarder import (DEFAULT_MAX_HELD_BYTES, HELD_OVERHEAD_BYTES, PortInUseError, UdpForwarder,
                                   main)

#: every test here times forwarder threads of this process (tests/conftest.py: frozen_heap)
pytestmark = pytest.mark.usefixtures("frozen_heap")

LO = "127.0.0.1"
# kernel receive timestamps; the socket module names the option only from Python 3.12 (Linux: 35)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def sink():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LO, 0))
    yield s
    s.close()


@pytest.fixture
def client():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def wait_for(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def collect(sock: socket.socket, n: int, timeout: float) -> list[tuple[float, bytes]]:
    """Up to n datagrams with their receive times, then a short check that nothing else comes.

    The times are the kernel's (SO_TIMESTAMPNS, when the socket has it): when the datagram reached the
    socket, not when this thread got round to reading it, so a busy machine does not bunch them.
    """
    if SO_TIMESTAMPNS is not None:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        sock.settimeout(max(0.001, deadline - time.monotonic()))
        try:
            data, anc, _, _ = sock.recvmsg(2048, 64)
        except TimeoutError:
            break
        stamp = next((c for lvl, typ, c in anc if lvl == socket.SOL_SOCKET and typ == SO_TIMESTAMPNS), None)
        if stamp is not None:
            sec, nsec = int.from_bytes(stamp[:8], sys.byteorder), int.from_bytes(stamp[8:16], sys.byteorder)
            out.append((sec + nsec * 1e-9, data))
        else:
            out.append((time.monotonic(), data))
    sock.settimeout(0.05)
    with pytest.raises(TimeoutError):
        sock.recv(2048)
    return out


def send_paced(sock: socket.socket, fwd: UdpForwarder, payload: bytes, n: int, chunk: int = 50) -> None:
    """Send n datagrams in chunks, each time waiting (briefly) until the forwarder has read them all, so the
    kernel's socket buffer never overflows and every datagram reaches the forwarder's own checks."""
    for start in range(0, n, chunk):
        for _ in range(min(chunk, n - start)):
            sock.sendto(payload, fwd.address)
        deadline = time.monotonic() + 0.5
        while fwd.stats.read < start + chunk and time.monotonic() < deadline:
            time.sleep(0.0002)


# A flood from another process: a thread of the test process shares the GIL with the forwarder and cannot
# outpace it, whereas an attacker's process runs on a core of its own. Prints "go" once the flood is on.
FLOOD = """
import select, socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
addr, junk, n = ("127.0.0.1", int(sys.argv[1])), bytes(100), 0
while not select.select([sys.stdin], [], [], 0)[0]:       # until the test says stop (or closes stdin)
    for _ in range(100):
        s.sendto(junk, addr)
    n += 100
    if n == 1000:
        print("go", flush=True)
print(n, flush=True)
"""


def start_flood(port: int) -> subprocess.Popen:
    """A flooding process; it runs until ``finish_flood`` stops it."""
    proc = subprocess.Popen([sys.executable, "-c", FLOOD, str(port)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    watchdog = threading.Timer(30.0, proc.kill)  # bounds the blocking readline below
    watchdog.start()
    try:
        assert proc.stdout.readline().strip() == "go"
    finally:
        watchdog.cancel()
    return proc


def finish_flood(proc: subprocess.Popen, until, guard_s: float = 120.0) -> int:
    """Stop the flood once ``until()`` holds — a count the forwarder reached, so the verdict does not depend
    on how fast this machine floods or reads (``guard_s`` only bounds a hang); returns the datagrams sent."""
    assert wait_for(until, guard_s), "the flood never reached what the test waits for"
    out, _ = proc.communicate("stop\n", timeout=30.0)
    assert proc.returncode == 0
    return int(out.split()[-1])


def test_forward_with_loss_balances(sink, client):
    n, p = 200, 0.2
    cfg = LinkConfig(loss=p, delay_s=0.5, seed=21)  # 0.5 link-s = 10 ms wall at time_scale 50
    with UdpForwarder((LO, 0), sink.getsockname(), cfg, time_scale=50).start() as fwd:
        for k in range(n):
            client.sendto(k.to_bytes(4, "big") + bytes(16), fwd.address)
            if k % 20 == 19:
                time.sleep(0.001)  # stay well inside the socket receive buffer
        assert wait_for(lambda: fwd.stats.received == n and fwd.stats.link.in_flight == 0, 3.0), fwd.stats
        got = collect(sink, fwd.stats.link.delivered, 2.0)
        s = fwd.stats
    ids = [int.from_bytes(d[:4], "big") for _, d in got]
    assert len(got) + s.link.lost == n == s.link.sent and s.forwarded == len(got) and s.send_errors == 0
    assert abs(s.link.lost - n * p) <= 4.5 * math.sqrt(n * p * (1 - p)), s.link
    assert ids == sorted(ids)
    # Losses depend only on the datagram index, so the simulated-time model predicts exactly which survive.
    model = Link(cfg)
    for k in range(n):
        model.send(k, b"")
    assert ids == [d.id for d in model.deliver_until(math.inf)]


def test_rate_limited_receive_times(sink, client):
    n, size, rate, scale = 30, 100, 10240.0, 10.0
    tx = (size + 28) * 8 / rate / scale  # 10 ms of wall clock per datagram
    cfg = LinkConfig(rate_bps=rate)
    with UdpForwarder((LO, 0), sink.getsockname(), cfg, time_scale=scale).start() as fwd:
        for _ in range(n):  # one burst: the line serialises it
            client.sendto(bytes(size), fwd.address)
        got = collect(sink, n, 3.0)
        late = fwd.stats.max_late_s
    assert len(got) == n
    t = [r for r, _ in got]
    span = t[-1] - t[0]
    assert 0.9 * (n - 1) * tx <= span <= (n - 1) * tx + 0.25, span
    # A forwarder that wakes up late sends what is overdue at once, so a pair of receive times may be
    # closer than the line allows by as much as the forwarder's own measured lateness (bounded below),
    # plus 15 ms of delivery noise; the simulated-time line itself never exceeds the rate (test_link).
    assert late < 0.1
    slack = 0.015 + late
    worst = min(t[j] - t[i] - (j - i) * tx for i in range(n) for j in range(i + 1, n))
    assert worst >= -slack, (worst, late)


@pytest.mark.parametrize("listen, to", [(("0.0.0.0", 0), (LO, 9)), ((LO, 0), ("10.0.0.1", 9)),
                                        (("example.com", 0), (LO, 9)), (("::1", 0), (LO, 9))])
def test_non_loopback_rejected(listen, to):
    with pytest.raises(ValueError, match="not IPv4 loopback"):
        UdpForwarder(listen, to)


def test_port_in_use_error_is_clear(capsys):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        holder.bind((LO, 0))
        port = holder.getsockname()[1]
        with pytest.raises(PortInUseError, match=rf"UDP port {port} .*already in use.*port 0"):
            UdpForwarder((LO, port), (LO, 9))
        assert main(["--listen", f"{LO}:{port}", "--to", f"{LO}:9", "--duration", "0.1"]) == 2
        assert f"UDP port {port}" in capsys.readouterr().err
    finally:
        holder.close()


def test_close_stops_thread_promptly():
    fwd = UdpForwarder((LO, 0), (LO, 9), LinkConfig(delay_s=100.0)).start()
    assert fwd.thread.is_alive()
    time.sleep(0.1)  # let the loop block in its selector
    t0 = time.monotonic()
    fwd.close()
    assert not fwd.thread.is_alive() and time.monotonic() - t0 < 1.0
    assert fwd._rx.fileno() == -1 and fwd._tx.fileno() == -1


def test_cli_duration_prints_stats(capsys):
    assert main(["--listen", f"{LO}:0", "--to", f"{LO}:9", "--loss", "0.1", "--duration", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "link: sent 0" in out and "foreign 0  dropped_full 0" in out and "max_held_bytes_seen 0" in out


@pytest.mark.parametrize("extra, code", [(["--accept-from", f"{LO}:5000", "--max-held-bytes", "none"], 0),
                                         (["--max-held-bytes", "1000"], 0),
                                         (["--accept-from", "10.0.0.1:5000"], 2),
                                         (["--accept-from", "nonsense"], 2)])
def test_cli_hardening_options(capsys, extra, code):
    assert main(["--listen", f"{LO}:0", "--to", f"{LO}:9", "--duration", "0.05", *extra]) == code
    if code:
        assert "udp_forwarder: error:" in capsys.readouterr().err


def test_cli_rejects_bad_max_held_bytes(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--listen", f"{LO}:0", "--to", f"{LO}:9", "--max-held-bytes", "-1"])
    assert exc.value.code == 2 and "max-held-bytes" in capsys.readouterr().err


def test_cli_ctrl_c_stops_cleanly():
    proc = subprocess.Popen([sys.executable, "-m", "channel.udp_forwarder", "--listen", f"{LO}:0",
                             "--to", f"{LO}:9"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    watchdog = threading.Timer(5.0, proc.kill)  # bounds the blocking readline below
    watchdog.start()
    try:
        assert "forwarding" in proc.stderr.readline()  # the loop is up
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=3.0)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait(2.0)
    assert proc.returncode == 0, err
    assert "received 0" in out and "Traceback" not in err


def test_flood_keeps_held_bytes_bounded(client):
    """20 000 datagrams of 1000 bytes into a link that holds them for 100 s: the default bound holds."""
    n, paced, size = 20_000, 5_000, 1000
    cost = size + HELD_OVERHEAD_BYTES
    fits = DEFAULT_MAX_HELD_BYTES // cost
    payload = bytes(size)  # one object: the test's own data must not show up in the measurement
    with UdpForwarder((LO, 0), (LO, 9), LinkConfig(delay_s=100.0)).start() as fwd:
        tracemalloc.start()
        try:
            base = tracemalloc.get_traced_memory()[0]
            send_paced(client, fwd, payload, paced)  # all of these reach the forwarder: exact counts
            assert wait_for(lambda: fwd.stats.read == paced, 1.0), fwd.stats
            for _ in range(n - paced):  # then as fast as possible (the kernel drops what overflows)
                client.sendto(payload, fwd.address)
            reads = [-1]
            assert wait_for(lambda: reads.append(fwd.stats.read) or reads[-1] == reads[-2], 1.0)  # quiet
            grown, peak = (m - base for m in tracemalloc.get_traced_memory())
        finally:
            tracemalloc.stop()
        s = fwd.stats
    assert s.balanced, s
    assert paced <= s.read <= n and s.foreign == 0
    assert s.received == fits and s.dropped_full == s.read - fits  # the first ones fit, the rest are dropped
    assert s.held_bytes == s.max_held_bytes_seen == fits * cost <= DEFAULT_MAX_HELD_BYTES
    assert s.link.in_flight == fits and s.forwarded == 0
    # Unbounded, the link would hold n * ~1.4 kB = 28 MB; bounded, memory tracks the bound.
    mib = 1 << 20
    assert grown < DEFAULT_MAX_HELD_BYTES + 1 * mib, grown / mib
    assert peak < DEFAULT_MAX_HELD_BYTES + 2 * mib, peak / mib


@pytest.mark.parametrize("bound, entered", [(10 * (100 + HELD_OVERHEAD_BYTES), 10), (None, 30)])
def test_max_held_bytes_exact_and_opt_out(client, bound, entered):
    with UdpForwarder((LO, 0), (LO, 9), LinkConfig(delay_s=100.0), max_held_bytes=bound).start() as fwd:
        send_paced(client, fwd, bytes(100), 30, chunk=10)
        assert wait_for(lambda: fwd.stats.read == 30, 1.0), fwd.stats
        s = fwd.stats
    assert s.balanced and s.received == entered and s.dropped_full == 30 - entered, s
    assert s.held_bytes == entered * (100 + HELD_OVERHEAD_BYTES)


def test_held_bytes_released_exactly(sink, client):
    """Every datagram's charge comes off once the link is done with it: delivered, lost in flight,
    tail-dropped, held back and overtaken, or duplicated (the copy holding it until it is out)."""
    n, size = 300, 50
    cost = size + HELD_OVERHEAD_BYTES
    cfg = LinkConfig(rate_bps=100_000, queue_bytes=2_000, delay_s=0.5, loss=0.2, duplicate=0.3,
                     duplicate_delay_s=1.0, reorder=0.2, reorder_delay_s=1.0, seed=5)  # link s; x50 faster
    with UdpForwarder((LO, 0), sink.getsockname(), cfg, time_scale=50) as fwd:
        burst = 100  # waiting in the socket when the loop starts: read at once, they overflow the link's queue
        for _ in range(burst):
            client.sendto(bytes(size), fwd.address)
        fwd.start()
        for _ in range(n - burst):  # then a trickle the line keeps up with (0.125 ms of line per datagram)
            time.sleep(0.0005)
            client.sendto(bytes(size), fwd.address)
        assert wait_for(lambda: fwd.stats.read == n, 1.0), fwd.stats
        assert fwd.stats.max_held_bytes_seen > 0
        assert wait_for(lambda: fwd.stats.held_bytes == 0, 1.0), fwd.stats
        s = fwd.stats
    assert s.balanced and s.link.in_flight == 0 and s.received == n, s
    ls = s.link
    assert min(ls.lost_queue, ls.lost_random, ls.duplicated, ls.reordered) > 0, ls  # every path was taken
    assert s.forwarded == ls.delivered + ls.duplicated
    assert s.max_held_bytes_seen <= (n - ls.lost_queue) * cost


def test_held_copy_still_counts(sink, client):
    """A duplicated datagram stays held after its original is forwarded, until its copy is."""
    n, size = 20, 10
    cost = size + HELD_OVERHEAD_BYTES
    cfg = LinkConfig(duplicate=1.0, duplicate_delay_s=0.5)  # copies 0.5 s after the originals
    with UdpForwarder((LO, 0), sink.getsockname(), cfg).start() as fwd:
        for k in range(n):
            client.sendto(k.to_bytes(size, "big"), fwd.address)
        assert len(collect(sink, n, 0.3)) == n  # the originals (and nothing else yet)
        s = fwd.stats
        assert s.link.delivered == n and s.link.duplicated == 0 and s.held_bytes == n * cost, s
        assert len(collect(sink, n, 1.0)) == n  # the copies
        assert wait_for(lambda: fwd.stats.held_bytes == 0, 0.2), fwd.stats
        assert fwd.stats.balanced


def test_accept_from_drops_foreign(sink, client):
    n = 50
    genuine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        genuine.bind((LO, 0))
        with UdpForwarder((LO, 0), sink.getsockname(),
                          accept_from=("localhost", genuine.getsockname()[1])).start() as fwd:
            for k in range(n):
                genuine.sendto(b"G" + k.to_bytes(4, "big"), fwd.address)
                client.sendto(b"F" + k.to_bytes(4, "big"), fwd.address)  # another port on the same host
            assert wait_for(lambda: fwd.stats.read == 2 * n, 1.0), fwd.stats
            got = [d for _, d in collect(sink, n, 1.0)]  # then checks that nothing else comes
            s = fwd.stats
    finally:
        genuine.close()
    assert got == [b"G" + k.to_bytes(4, "big") for k in range(n)]
    assert s.balanced and s.foreign == n and s.received == s.forwarded == n and s.dropped_full == 0, s


@pytest.mark.parametrize("kwargs", [dict(accept_from=("10.0.0.1", 5000)), dict(accept_from=(LO, 0)),
                                    dict(max_held_bytes=0), dict(max_held_bytes=True), dict(max_held_bytes=1.5)])
def test_hardening_arguments_validated(kwargs):
    with pytest.raises(ValueError, match="accept_from|accept-from|max_held_bytes"):
        UdpForwarder((LO, 0), (LO, 9), **kwargs)


@pytest.mark.skipif(SO_TIMESTAMPNS is None, reason="needs kernel receive timestamps")
def test_foreign_flood_does_not_delay_genuine(sink):
    """A flood from another process: genuine datagrams sent in its middle are forwarded promptly."""
    genuine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        genuine.bind((LO, 0))
        sink.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # before anything arrives: stamped on arrival
        with UdpForwarder((LO, 0), sink.getsockname(), accept_from=genuine.getsockname()).start() as fwd:
            flood = start_flood(fwd.address[1])
            sent = 40
            for k in range(sent):  # 0.2 s of genuine traffic, all inside the flood
                genuine.sendto(struct.pack("<id", k, time.time()), fwd.address)
                time.sleep(0.005)
            flooded = finish_flood(flood, lambda: fwd.stats.foreign > 10_000)
            got = collect(sink, sent, 0.3)  # kernel receive stamps are CLOCK_REALTIME, like time.time()
            s = fwd.stats
    finally:
        genuine.close()
    assert flooded > 10_000 and s.foreign > 10_000, (flooded, s)  # a real flood reached the forwarder
    assert s.balanced and s.received == s.forwarded == len(got), s
    # The flood may fill the kernel's socket buffer, which then drops datagrams before the forwarder can
    # read them, genuine ones too (on a loaded machine most of them: that is outside the forwarder's
    # reach); those that are read must not wait behind the flood.
    assert len(got) >= 1, (len(got), s)
    latency = [stamp - struct.unpack("<id", d)[1] for stamp, d in got]
    assert max(latency) < 0.2, max(latency)


def test_flood_interleaves_forwarding():
    """Unfiltered flood faster than the forwarder can read: due datagrams still go out between batches
    (draining the socket first would leave all of them waiting until the flood ends). Unbounded, so that
    every flood datagram costs the whole path through the link rather than a cheap drop."""
    with UdpForwarder((LO, 0), (LO, 9), max_held_bytes=None).start() as fwd:
        flood = start_flood(fwd.address[1])
        flooded = finish_flood(flood, lambda: fwd.stats.read > 10_000)
        assert wait_for(lambda: (s := fwd.stats).forwarded + s.send_errors == s.received, 1.0), fwd.stats
        s = fwd.stats
    assert s.read > 10_000 and flooded > 10_000, (flooded, s)
    assert s.balanced and s.link.in_flight == 0, s
    assert s.max_late_s < 0.2, s.max_late_s
