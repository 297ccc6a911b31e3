"""Tests of the wall-clock UDP forwarder (channel.udp_forwarder) on 127.0.0.1 with ephemeral ports."""
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from channel.link import Link, LinkConfig
from channel.udp_forwarder import PortInUseError, UdpForwarder, main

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
    assert "link: sent 0" in capsys.readouterr().out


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
