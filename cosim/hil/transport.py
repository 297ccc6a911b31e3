"""What the HIL processes share besides the wire format: UDP addresses and sockets, the stop flag
(signals, a vanished parent), and the append-only JSON-lines records each node writes per period."""
from __future__ import annotations

import json
import os
import signal
import socket
from pathlib import Path
from typing import Any

import numpy as np

from channel.address import parse_address  # noqa: F401  (re-exported: the nodes' CLI parses with it)
from channel.udp_forwarder import bind_listen

POLL_S = 0.05          # longest wait between checks of the stop flag
MAX_DATAGRAM = 65535


def bind_udp(addr: tuple[str, int], what: str) -> socket.socket:
    """A bound (blocking) UDP socket; a port in use raises PortInUseError naming ``what`` and the address."""
    return bind_listen(addr, what, blocking=True)


def vec(theta: np.ndarray) -> dict[str, list[float]] | list[float]:
    """JSON form of a vector (floats round-trip exactly through json)."""
    theta = np.asarray(theta)
    if np.iscomplexobj(theta):
        return {"re": theta.real.tolist(), "im": theta.imag.tolist()}
    return theta.astype(float).tolist()


def unvec(v) -> np.ndarray:
    if isinstance(v, dict):
        return np.array(v["re"]) + 1j * np.array(v["im"])
    return np.array(v, dtype=float)


class Records:
    """Append-only JSON-lines file, flushed after every line (None = discard)."""

    def __init__(self, path: str | Path | None):
        self._f = open(path, "a", buffering=1) if path else None

    def write(self, **rec: Any) -> None:
        if self._f is not None:
            self._f.write(json.dumps(rec, allow_nan=True) + "\n")
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def read_records(path: str | Path) -> list[dict]:
    """Lines of a records file; a torn last line (process killed mid-write) is skipped."""
    out = []
    p = Path(path)
    if not p.is_file():
        return out
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class StopFlag:
    """Set by SIGINT/SIGTERM, or when the parent process is gone (``watch_parent``)."""

    def __init__(self, watch_parent: bool = False):
        self.reason: str | None = None
        self._ppid = os.getppid() if watch_parent else None

    def install(self) -> StopFlag:
        def handler(signum, _frame):
            self.reason = signal.Signals(signum).name
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        return self

    def __bool__(self) -> bool:
        if self.reason is None and self._ppid is not None and os.getppid() != self._ppid:
            self.reason = "parent_exited"
        return self.reason is not None
