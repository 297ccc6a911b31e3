"""UDP addresses on the wire: ``HOST:PORT`` parsing and the loopback-only rule of the tools that emulate or
attack a link (the forwarder, the attacker), which must never touch a real network."""
from __future__ import annotations

import ipaddress


def parse_address(text: str, min_port: int = 0) -> tuple[str, int]:
    """``"127.0.0.1:14550"`` → ``("127.0.0.1", 14550)``; ``localhost`` → 127.0.0.1; ValueError says the form."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not min_port <= int(port) <= 65535:
        raise ValueError(f"address {text!r} must be HOST:PORT with PORT in {min_port}..65535, e.g. 127.0.0.1:14550")
    return ("127.0.0.1" if host == "localhost" else host), int(port)


def loopback(host: str, what: str, who: str) -> str:
    """``host`` if it is an IPv4 loopback address (127.0.0.0/8; ``localhost`` → 127.0.0.1), else ValueError
    naming ``what`` address it is and ``who`` refuses it."""
    host = "127.0.0.1" if host == "localhost" else host
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        addr = None
    if not (isinstance(addr, ipaddress.IPv4Address) and addr.is_loopback):
        raise ValueError(f"{what} address {host!r} is not IPv4 loopback: {who} only uses 127.0.0.0/8 "
                         "(give e.g. 127.0.0.1:14550)")
    return host
