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


def outcome_text(kind: str, reason: str | None, duplicate: bool = False, corrupted: bool = False) -> str:
    """The receive path's verdict on one datagram (``channel.receive``), as a capture comment."""
    text = kind if reason is None else f"{kind}: {reason}"
    return text + (" (a duplicate copy)" if duplicate else "") + (" (corrupted on the link)" if corrupted else "")


class PcapngFile:
    """A pcapng file of raw IPv4 packets (python-pcapng), appended in time order."""

    def __init__(self, path: Path, name: str, description: str) -> None:
        import pcapng                                   # python-pcapng: the file format is the library's
        from pcapng import blocks
        self.path = path
        self._file = open(path, "wb")
        self._blocks = blocks
        self.shb = blocks.SectionHeader(options={"shb_userappl": "cosim-ncs"})
        self.shb.new_member(blocks.InterfaceDescription, link_type=LINKTYPE_RAW,
                            options={"if_name": name, "if_description": description, "if_tsresol": b"\x06"})
        self.writer = pcapng.FileWriter(self._file, self.shb)

    def add(self, us: int, packet: bytes, comment: str | None = None) -> None:
        epb = self.shb.new_member(self._blocks.EnhancedPacket)
        epb.timestamp_high, epb.timestamp_low = us >> 32, us & 0xFFFFFFFF
        epb.packet_data = packet
        if comment:
            epb.options["opt_comment"] = comment
        self.writer.write_block(epb)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_pcapng(path: str | Path) -> list[tuple[int, bytes, str | None]]:
    """(time in µs, packet bytes, comment or None) of every packet of a pcapng file (python-pcapng)."""
    from pcapng import FileScanner
    from pcapng.blocks import EnhancedPacket
    out = []
    with open(path, "rb") as f:
        for block in FileScanner(f):
            if isinstance(block, EnhancedPacket):
                comment = block.options["opt_comment"] if "opt_comment" in block.options else None
                out.append((block.timestamp_high << 32 | block.timestamp_low, bytes(block.packet_data), comment))
    return out


class CaptureFiles:
    """One side of one direction: ``stem.tlog`` and ``stem.pcapng``, appended in time order."""

    def __init__(self, stem: Path, src: tuple[str, int], dst: tuple[str, int], description: str) -> None:
        self.stem, self.src, self.dst = stem, src, dst
        self.tlog = open(stem.with_suffix(".tlog"), "wb")
        self.pcap = PcapngFile(stem.with_suffix(".pcapng"), stem.name, description)
        self.packets = self.frame_bytes = self.wire_bytes = 0

    def add(self, t_s: float, frame: bytes, comment: str | None = None, src: tuple[str, int] | None = None,
            dst: tuple[str, int] | None = None) -> None:
        """One datagram at time ``t_s`` (``src``/``dst``: its own addresses, e.g. an attacker's source)."""
        us = max(0, int(round(t_s * 1e6)))
        self.tlog.write(struct.pack(">Q", us) + frame)
        packet = ip_udp(src or self.src, dst or self.dst, frame, ident=self.packets)
        self.pcap.add(us, packet, comment)
        self.packets += 1
        self.frame_bytes += len(frame)
        self.wire_bytes += len(packet)

    def flush(self) -> None:
        self.tlog.flush()
        self.pcap.flush()

    def close(self) -> None:
        self.tlog.close()
        self.pcap.close()


class LinkCapture:
    """The captures of a run's two directions (module docstring).  ``addresses``: (controller, plant)."""

    def __init__(self, directory: str | Path, controller: tuple[str, int] = CONTROLLER_ADDRESS,
                 plant: tuple[str, int] = PLANT_ADDRESS, clock: str = "simulated",
                 files: tuple[tuple[str, str], ...] | None = None, hold_sent: bool = True) -> None:
        """``files``: the (direction, side) pairs to write (default all four; a HIL node writes its own two);
        ``hold_sent``: hold sent datagrams until ``settle`` (False: write them at once, uncommented — a HIL
        node does not know their fates; ``annotate_sent`` adds them after the run)."""
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        ends = {"control": (controller, plant), "state": (plant, controller)}
        self.files: dict[tuple[str, str], CaptureFiles] = {}
        self.hold_sent = hold_sent
        for direction in DIRECTIONS:
            src, dst = ends[direction]
            for side in SIDES:
                if files is not None and (direction, side) not in files:
                    continue
                self.files[direction, side] = CaptureFiles(
                    self.directory / f"{direction}_{side}", src, dst,
                    f"{direction} datagrams {src[0]}:{src[1]} -> {dst[0]}:{dst[1]} as {side} ({clock} time)")
        # sent datagrams waiting for their fate: (link id, t, frame, comment or None, settled)
        self._held: dict[str, deque[list[Any]]] = {d: deque() for d in DIRECTIONS}
        self._by_id: dict[str, dict[int, list[Any]]] = {d: {} for d in DIRECTIONS}
        self.closed = False

    def sent(self, direction: str, t_s: float, frame: bytes, link_id: int = -1,
             dst: tuple[str, int] | None = None) -> None:
        if not self.hold_sent:
            self.files[direction, "sent"].add(t_s, bytes(frame), None, dst=dst)
            return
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

    def received(self, direction: str, t_s: float, frame: bytes, outcome: str,
                 src: tuple[str, int] | None = None) -> None:
        self.files[direction, "received"].add(t_s, bytes(frame), outcome, src=src)

    def flush(self) -> None:
        """Write the settled prefix of each direction's sent datagrams; flush every file."""
        for direction, held in self._held.items():
            if not held:
                continue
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


#: receive outcomes that took the datagram in (or a copy of one already taken): no comment on the sender's side
_ARRIVED = ("accepted", "complete", "ignored", "duplicate")


def annotate_sent(directory: str | Path, direction: str) -> dict[str, int]:
    """After a run whose nodes captured their own sides (``cosim hil --capture``): comment each datagram of
    ``<direction>_sent.pcapng`` with its fate as the receiver's capture shows it — matched by its bytes — so
    the sender's file says what ``cosim run``'s does: ``lost`` (it never reached the receiving node), ``late``,
    ``rejected: <reason>``; nothing for one that was taken.  Returns the counts of each fate."""
    directory = Path(directory)
    sent_path = directory / f"{direction}_sent.pcapng"
    arrived: dict[bytes, deque[str]] = {}
    for _, packet, comment in read_pcapng(directory / f"{direction}_received.pcapng"):
        arrived.setdefault(packet[IP_UDP_BYTES:], deque()).append(comment or "")
    rows = read_pcapng(sent_path)
    tmp = sent_path.with_suffix(".pcapng.tmp")
    out = PcapngFile(tmp, sent_path.stem, f"{direction} datagrams as sent (wall time), fates from the receiver")
    counts = {"taken": 0, "lost": 0, "late": 0, "rejected": 0, "other": 0}
    try:
        for us, packet, _ in rows:
            seen = arrived.get(packet[IP_UDP_BYTES:])
            outcome = seen.popleft() if seen else None
            if outcome is None:
                comment, fate = "lost: never reached the receiving node (dropped on the link, or still in flight " \
                                "when the run ended)", "lost"
            elif outcome.startswith(_ARRIVED):
                comment, fate = None, "taken"
            elif outcome.startswith("late"):
                comment, fate = "late", "late"
            elif outcome.startswith(("rejected", "foreign")):
                comment, fate = "rejected: " + outcome.split(": ", 1)[-1], "rejected"
            else:
                comment, fate = outcome, "other"
            counts[fate] += 1
            out.add(us, packet, comment)
    finally:
        out.close()
    tmp.replace(sent_path)
    return counts
