"""What goes on the wire, field by field: the layout of one MAVLink 2 frame of our dialect.

``frame_layout(frame)`` lists (offset, size, name, value) for the header, each payload field in wire
order (MAVLink 2 sorts fields by size; trailing zero bytes of the payload are truncated, the receiver
reads them as zero), the CRC and the optional signature.  ``format_layout`` renders it as hex with the
fields beside it, which is what ``cosim frame`` prints.  ``bit_layout`` goes down to the bit: the data
field split into the packet's index code, each value (with the coefficient it is) and the padding, as
``cosim frame --explain`` prints and draws it (the data's layout is channel/codec.py's docstring).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from channel.codec import BASES, INDEX_CODINGS, VALUE_CODINGS
from channel.dialect import cosim_ncs as mav

_MESSAGES = {cls.id: cls for cls in (mav.MAVLink_sparse_control_message, mav.MAVLink_sparse_plan_message,
                                     mav.MAVLink_plant_state_message)}
_ENUMS = {"basis": BASES, "index_coding": INDEX_CODINGS, "value_coding": VALUE_CODINGS}
_SIZES = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4, "i": 4, "f": 4, "d": 8, "Q": 8, "q": 8}


@dataclass(frozen=True)
class FieldSpan:
    offset: int
    size: int
    name: str
    value: str


def frame_layout(frame: bytes) -> list[FieldSpan]:
    """Spans covering every byte of ``frame`` (a well-formed frame of our dialect)."""
    if len(frame) < 12 or frame[0] != 0xFD:
        raise ValueError("not a MAVLink 2 frame (expected magic 0xFD and at least 12 bytes)")
    length, incompat, compat, seq, sysid, compid = frame[1:7]
    msgid = int.from_bytes(frame[7:10], "little")
    cls = _MESSAGES.get(msgid)
    spans = [FieldSpan(0, 1, "magic", "0xFD (MAVLink 2)"), FieldSpan(1, 1, "len", f"{length} payload bytes"),
             FieldSpan(2, 1, "incompat_flags", f"{incompat:#04x}" + (" (signed)" if incompat & 1 else "")),
             FieldSpan(3, 1, "compat_flags", f"{compat:#04x}"), FieldSpan(4, 1, "seq", str(seq)),
             FieldSpan(5, 1, "sysid", str(sysid)), FieldSpan(6, 1, "compid", str(compid)),
             FieldSpan(7, 3, "msgid", f"{msgid} ({cls.msgname if cls else 'unknown'})")]
    payload = frame[10:10 + length]
    if cls is not None:
        full = payload + bytes(struct.calcsize(cls.unpacker.format) - len(payload))
        values = cls.unpacker.unpack(full)
        offset, vi = 0, 0
        codes = [c for c in cls.native_format.decode()[1:]]
        for name, n, code in zip(cls.ordered_fieldnames, cls.array_lengths, codes):
            count = max(n, 1)
            size = _SIZES[code] * count
            vals = values[vi:vi + count]
            vi += count
            if offset >= len(payload):
                spans.append(FieldSpan(10 + offset, 0, name, f"truncated (reads as zero), {size} bytes saved"))
            else:
                shown = min(size, len(payload) - offset)
                text = str(vals[0]) if count == 1 else _array_text(vals, shown // _SIZES[code])
                if name in _ENUMS and vals[0] < len(_ENUMS[name]):
                    text += f" ({_ENUMS[name][vals[0]]})"
                spans.append(FieldSpan(10 + offset, shown, name, text + (" …truncated" if shown < size else "")))
            offset += size
    else:
        spans.append(FieldSpan(10, length, "payload", "unknown message"))
    spans.append(FieldSpan(10 + length, 2, "checksum", f"{int.from_bytes(frame[10 + length:12 + length], 'little'):#06x}"))
    if incompat & 1:
        base = 12 + length
        spans += [FieldSpan(base, 1, "signature.link_id", str(frame[base])),
                  FieldSpan(base + 1, 6, "signature.timestamp", str(int.from_bytes(frame[base + 1:base + 7], "little"))),
                  FieldSpan(base + 7, 6, "signature", frame[base + 7:base + 13].hex())]
    return spans


def _array_text(vals, shown: int) -> str:
    head = ", ".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in vals[:min(shown, 12)])
    return f"[{head}{', …' if shown > 12 else ''}] ({shown} on the wire)"


def format_layout(frame: bytes) -> str:
    lines = [f"{len(frame)} bytes on the wire (+ 28 bytes IPv4/UDP headers)"]
    for s in frame_layout(frame):
        chunk = frame[s.offset:s.offset + s.size]
        hexs = chunk[:16].hex(" ") + (" …" if len(chunk) > 16 else "")
        lines.append(f"  {s.offset:4d}  {s.size:3d}  {s.name:20s} {s.value:40s} {hexs}")
    return "\n".join(lines)


# -- bit by bit (``cosim frame --explain``) -------------------------------------------------------------------
#: what each bit of a frame is for: the parts ``bit_layout`` labels, in the order they appear
PARTS = ("header", "field", "index", "value", "padding", "truncated", "crc", "signature")


@dataclass(frozen=True)
class BitSpan:
    start: int          # bit offset in the frame (bit 0 = the MSB of byte 0)
    bits: int
    part: str           # one of PARTS
    name: str
    value: str
    missing: int = 0    # "truncated": bits of the packet MAVLink cut off the wire (trailing zero bytes)


def packet_bits(packet) -> list[BitSpan]:
    """The packet's data bits (channel/codec.py's layout) labelled: the index code — each fixed index, the
    bitmap or the enumerative rank — then every value with the coefficient it belongs to; offsets are bits
    of the packet's data, MSB first."""
    import math

    from channel.codec import CodecError, decode, index_space
    from channel.index_code import read_indices
    p = packet
    per = index_space(p.n_coeffs, p.basis)
    n = per * p.horizon
    bits = int.from_bytes(p.data, "big") >> (8 * len(p.data) - p.data_bits) if p.data else 0
    idx, used = read_indices(bits, p.data_bits, p.index_coding, n, p.n_support, CodecError)
    theta = decode(p)
    spans: list[BitSpan] = []
    label = (lambda j: f"j={j}") if p.horizon == 1 else (lambda j: f"h={j // per} j={j % per}")
    if p.index_coding == "fixed":
        w = (n - 1).bit_length()
        spans += [BitSpan(i * w, w, "index", f"index {i}", label(j)) for i, j in enumerate(idx)]
    elif p.index_coding == "bitmap":
        spans.append(BitSpan(0, used, "index", "bitmap", f"{p.n_support} of {n} bits set"))
    else:
        rank = bits >> (p.data_bits - used) if used else 0
        spans.append(BitSpan(0, used, "index", "enumerative rank",
                             f"{rank} < C({n},{p.n_support}) = {math.comb(n, p.n_support)}"))
    at, b = used, p.value_bits
    rows = np.atleast_2d(theta)
    for j in idx:
        h, jj = divmod(j, per)
        row = rows[h]
        if p.basis == "real":
            parts = [("θ", float(row[jj]))]
        else:
            m = p.n_coeffs // 2
            c = complex(row[m + jj])
            parts = [("Re θ", c.real)] + ([("Im θ", c.imag)] if jj else [])
        for what, v in parts:
            code = bits >> (p.data_bits - at - b) & ((1 << b) - 1)
            q = f", code {code}" if p.value_coding == "uniform" else ""
            spans.append(BitSpan(at, b, "value", f"{what} {label(j)}", f"{v:.6g} ({p.value_coding}{q})"))
            at += b
    return spans


def bit_layout(frame: bytes, packet=None, fragment: int = 0, chunk_bytes: int | None = None) -> list[BitSpan]:
    """Every bit of ``frame`` labelled (header, the message's fields, index code, values, padding, CRC,
    signature).  ``packet``: the EncodedPacket the frame carries fragment ``fragment`` of, with chunks of
    ``chunk_bytes`` (SPARSE_CONTROL 235, SPARSE_PLAN 234); without it the data field is one span.
    Bytes MAVLink truncated off the payload (trailing zeros) are not on the wire and get no bits."""
    spans: list[BitSpan] = []
    for s in frame_layout(frame):
        if s.size == 0:
            continue
        part = ("header" if s.offset < 10 else "crc" if s.name == "checksum" else
                "signature" if s.name.startswith("signature") else "field")
        if s.name != "data" or packet is None:
            spans.append(BitSpan(8 * s.offset, 8 * s.size, part, s.name, s.value))
            continue
        lo = 8 * fragment * chunk_bytes                     # this chunk's first bit of the packet's data
        hi = lo + 8 * s.size                                # its last bit on the wire
        top = min(lo + 8 * chunk_bytes, packet.data_bits)   # its last bit of the packet's data
        cut_off = []
        for ps in packet_bits(packet):
            a, z = max(ps.start, lo), min(ps.start + ps.bits, hi)
            if a < z:
                cut = "" if (a, z) == (ps.start, ps.start + ps.bits) else " (part: the rest in the next fragment)"
                spans.append(BitSpan(8 * s.offset + a - lo, z - a, ps.part, ps.name, ps.value + cut))
            a, z = max(ps.start, hi), min(ps.start + ps.bits, top)
            if a < z:
                cut_off.append(BitSpan(8 * (s.offset + s.size), 0, "truncated", ps.name,
                                       f"{z - a} bits not on the wire: zero, in the trailing zero bytes MAVLink "
                                       "truncates (the receiver reads them as zero)", missing=z - a))
        end = min(packet.data_bits, hi)
        if end < hi:
            spans.append(BitSpan(8 * s.offset + max(end, lo) - lo, hi - max(end, lo), "padding", "padding",
                                 "zeros to the byte (the data ends)"))
        spans += cut_off
    return spans


def explain_lines(spans: list[BitSpan], frame_bytes: int) -> list[str]:
    """A terminal table of ``bit_layout``, and the bits each part takes."""
    lines = [f"  {'bits':>11}  {'n':>4}  {'part':9}  {'field':22}  value"]
    for s in spans:
        lines.append(f"  {s.start:5d}–{s.start + s.bits - 1:<5d}  {s.bits:4d}  {s.part:9}  {s.name:22}  {s.value}")
    total = {p: sum(s.bits + s.missing for s in spans if s.part == p) for p in PARTS}
    lines.append(f"  {8 * frame_bytes} bits in {frame_bytes} bytes: " +
                 ", ".join(f"{p} {total[p]}" + (" off the wire" if p == "truncated" else "")
                           for p in PARTS if total[p]) + " (+ 224 bits of IPv4/UDP headers)")
    return lines
