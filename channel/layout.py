"""What goes on the wire, field by field: the layout of one MAVLink 2 frame of our dialect.

``frame_layout(frame)`` lists (offset, size, name, value) for the header, each payload field in wire
order (MAVLink 2 sorts fields by size; trailing zero bytes of the payload are truncated, the receiver
reads them as zero), the CRC and the optional signature.  ``format_layout`` renders it as hex with the
fields beside it, which is what ``cosim frame`` prints.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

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
