"""Link captures: every datagram of a run in the files MAVLink and network tools read.

For each direction of a run's links — ``control`` (controller → plant: SPARSE_CONTROL / SPARSE_PLAN) and
``state`` (plant → controller: PLANT_STATE) — and each side, as *sent* and as *received*, a capture writes

* ``<direction>_<side>.tlog``: the MAVLink telemetry log of pymavlink, QGroundControl and MAVExplorer —
  each frame prefixed by its time as an 8-byte big-endian count of microseconds (``mavutil`` reads it with
  ``mavlink_connection(path)``; ``cosim mavlogdump`` runs pymavlink's ``mavlogdump.py`` on it);
* ``<direction>_<side>.pcapng``: the same datagrams as IPv4/UDP packets (link type RAW: the packet starts
  at its IPv4 header), the 20 + 8 header bytes that the accounting adds to every frame
  (``LinkConfig.overhead_bytes`` = 28), between the nodes' addresses and ports, written with the
  python-pcapng library; Wireshark and ``tshark`` read it, with the Lua dissector that mavgen generates for
  the dialect (``channel.dialect.tools``).

Times are simulated seconds in ``cosim run`` (the link's own clock) and wall-clock seconds in ``cosim hil``.
The sender's files mark each datagram that did not arrive intact by its deadline with a pcapng comment
(``lost: <cause>``, ``late``, ``rejected: <reason>``), known only once its fate is settled, so sent
datagrams are held until then (``settle``) and written in send order; ``close`` writes what is left
(``lost: in_flight``, as the accounting counts it).  The receiver's files hold every datagram that arrived — duplicates,
corrupted copies and anything forged included — each with the receive path's outcome as its comment
(``accepted``, ``complete``, ``rejected: <reason>``, …).  A run that stops half-way keeps what was captured:
the writers flush per period and ``close`` runs in the caller's ``finally``.
"""
from __future__ import annotations

import ipaddress
import struct
from collections import deque
from pathlib import Path
from typing import Any

#: the nodes' addresses in a single-process run (no sockets there): the plant on MAVLink's usual UDP port,
#: which mavgen's Wireshark dissector is bound to, the controller beside it
PLANT_ADDRESS = ("127.0.0.1", 14550)
CONTROLLER_ADDRESS = ("127.0.0.1", 14551)
#: IPv4 + UDP header bytes (``channel.link.LinkConfig.overhead_bytes``)
IP_UDP_BYTES = 28
#: pcapng link type RAW (the packet begins with its IP header; LINKTYPE_RAW = 101)
LINKTYPE_RAW = 101
DIRECTIONS = ("control", "state")
SIDES = ("sent", "received")


def _checksum(data: bytes) -> int:
    """The Internet checksum (RFC 1071) of ``data``."""
    if len(data) % 2:
        data += b"\0"
    s = sum(struct.unpack(f"!{len(data) // 2}H", data))
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def ip_udp(src: tuple[str, int], dst: tuple[str, int], payload: bytes, ident: int = 0) -> bytes:
    """``payload`` as one IPv4/UDP datagram from ``src`` to ``dst`` (checksums filled in, DF set, TTL 64)."""
    s_ip, d_ip = ipaddress.IPv4Address(src[0]).packed, ipaddress.IPv4Address(dst[0]).packed
    udp_len = 8 + len(payload)
    total = 20 + udp_len
    if total > 0xFFFF:
        raise ValueError(f"a datagram of {len(payload)} bytes does not fit one IPv4 packet")
    header = struct.pack("!BBHHHBBH4s4s", 0x45, 0, total, ident & 0xFFFF, 0x4000, 64, 17, 0, s_ip, d_ip)
    header = header[:10] + struct.pack("!H", _checksum(header)) + header[12:]
    pseudo = s_ip + d_ip + struct.pack("!BBH", 0, 17, udp_len)
    udp = struct.pack("!HHHH", src[1], dst[1], udp_len, 0) + payload
    csum = _checksum(pseudo + udp) or 0xFFFF
    return header + udp[:6] + struct.pack("!H", csum) + udp[8:]


class CaptureFiles:
    """One side of one direction: ``stem.tlog`` and ``stem.pcapng``, appended in time order."""

    def __init__(self, stem: Path, src: tuple[str, int], dst: tuple[str, int], description: str) -> None:
        import pcapng                                   # python-pcapng: the file format is the library's
        from pcapng import blocks
        self.stem, self.src, self.dst = stem, src, dst
        self.tlog = open(stem.with_suffix(".tlog"), "wb")
        self._pcap_file = open(stem.with_suffix(".pcapng"), "wb")
        self._blocks = blocks
        self.shb = blocks.SectionHeader(options={"shb_userappl": "cosim-ncs", "shb_os": "simulated link"})
        self.shb.new_member(blocks.InterfaceDescription, link_type=LINKTYPE_RAW,
                            options={"if_name": stem.name, "if_description": description, "if_tsresol": b"\x06"})
        self.pcap = pcapng.FileWriter(self._pcap_file, self.shb)
        self.packets = self.frame_bytes = self.wire_bytes = 0

    def add(self, t_s: float, frame: bytes, comment: str | None = None) -> None:
        us = max(0, int(round(t_s * 1e6)))
        self.tlog.write(struct.pack(">Q", us) + frame)
        packet = ip_udp(self.src, self.dst, frame, ident=self.packets)
        epb = self.shb.new_member(self._blocks.EnhancedPacket)
        epb.timestamp_high, epb.timestamp_low = us >> 32, us & 0xFFFFFFFF
        epb.packet_data = packet
        if comment:
            epb.options["opt_comment"] = comment
        self.pcap.write_block(epb)
        self.packets += 1
        self.frame_bytes += len(frame)
        self.wire_bytes += len(packet)

    def flush(self) -> None:
        self.tlog.flush()
        self._pcap_file.flush()

    def close(self) -> None:
        self.tlog.close()
        self._pcap_file.close()


class LinkCapture:
    """The captures of a run's two directions (module docstring).  ``addresses``: (controller, plant)."""

    def __init__(self, directory: str | Path, controller: tuple[str, int] = CONTROLLER_ADDRESS,
                 plant: tuple[str, int] = PLANT_ADDRESS, clock: str = "simulated") -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        ends = {"control": (controller, plant), "state": (plant, controller)}
        self.files: dict[tuple[str, str], CaptureFiles] = {}
        for direction in DIRECTIONS:
            src, dst = ends[direction]
            for side in SIDES:
                self.files[direction, side] = CaptureFiles(
                    self.directory / f"{direction}_{side}", src, dst,
                    f"{direction} datagrams {src[0]}:{src[1]} -> {dst[0]}:{dst[1]} as {side} ({clock} time)")
        # sent datagrams waiting for their fate: (link id, t, frame, comment or None, settled)
        self._held: dict[str, deque[list[Any]]] = {d: deque() for d in DIRECTIONS}
        self._by_id: dict[str, dict[int, list[Any]]] = {d: {} for d in DIRECTIONS}
        self.closed = False

    def sent(self, direction: str, t_s: float, frame: bytes, link_id: int) -> None:
        entry = [link_id, t_s, bytes(frame), None, False]
        self._held[direction].append(entry)
        self._by_id[direction][link_id] = entry

    def settle(self, direction: str, link_id: int, comment: str | None = None) -> None:
        """Datagram ``link_id``'s fate is known: ``comment`` None for one that arrived intact and on time."""
        entry = self._by_id[direction].pop(link_id, None)
        if entry is not None:
            entry[3], entry[4] = comment, True

    def pending(self, direction: str) -> list[int]:
        return list(self._by_id[direction])

    def received(self, direction: str, t_s: float, frame: bytes, outcome: str) -> None:
        self.files[direction, "received"].add(t_s, bytes(frame), outcome)

    def flush(self) -> None:
        """Write the settled prefix of each direction's sent datagrams; flush every file."""
        for direction, held in self._held.items():
            out = self.files[direction, "sent"]
            while held and held[0][4]:
                _, t, frame, comment, _ = held.popleft()
                out.add(t, frame, comment)
        for f in self.files.values():
            f.flush()

    def close(self) -> None:
        if self.closed:
            return
        for direction in DIRECTIONS:
            for entry in self._held[direction]:
                if not entry[4]:
                    entry[3], entry[4] = "lost: in_flight (still in the link at the end of the run)", True
        self.flush()
        for f in self.files.values():
            f.close()
        self.closed = True

    def counts(self) -> dict[str, dict[str, int]]:
        """Per file: datagrams, frame bytes and wire bytes (frames + 28-byte IPv4/UDP headers)."""
        return {f"{d}_{s}": {"datagrams": f.packets, "frame_bytes": f.frame_bytes, "wire_bytes": f.wire_bytes}
                for (d, s), f in self.files.items()}

    def paths(self) -> list[Path]:
        return [f.stem.with_suffix(ext) for f in self.files.values() for ext in (".tlog", ".pcapng")]

    def __enter__(self) -> "LinkCapture":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
