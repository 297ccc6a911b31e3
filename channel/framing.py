"""MAVLink 2 framing of codec packets and plant states (dialect channel/dialect/cosim_ncs.xml).

Frame = 10-byte header (0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid[3]) + payload
(trailing zero bytes truncated, MAVLink 2) + CRC-16/MCRF4XX over header[1:] + payload + crc_extra
[+ 13-byte signature: link_id, 48-bit timestamp (10 us units), sig = sha256(key + frame[:-6])[:6]].
Each UDP datagram carries exactly one frame and is parsed on its own (no stream parser state), so a
corrupt datagram can never swallow the next one. Frames are built and parsed with ``struct`` and
channel/wire.py: the bytes pymavlink's generated code builds for the same message (signed or not), and
pymavlink's parser accepts them (tests/channel/test_wire.py); the payload layouts are checked against the
generated dialect when this module loads.

SPARSE_CONTROL fragment layout: the codec's ``data`` (ceil(data_bits/8) bytes) is cut into chunks of
``CHUNK_BYTES`` = 235 (the largest that keeps the payload within 255 bytes); frag_count =
max(1, ceil(len(data)/235)); fragment i carries bytes [235 i, 235 (i+1)) and repeats every header
field, so the receiver checks that all fragments agree. The chunk length is implied by data_bits, so
wire truncation of trailing zeros loses nothing; bytes beyond it must be zero.  A plan of H ≥ 2 periods
(``EncodedPacket.horizon``, packetized predictive control) goes as SPARSE_PLAN: the same fields plus
``horizon`` before the data, chunks of ``PLAN_CHUNK_BYTES`` = 234; a one-period packet is SPARSE_CONTROL,
byte for byte as before.

Signing: with ``signing_key`` every outgoing frame is signed and an incoming frame is accepted only if it
is signed, its signature verifies and its timestamp is fresh (``_check_fresh``): within ``replay_window``
(10 us units) of the receiver's own clock, either side (so a frame recorded a day, a year or at
timestamp 0 is refused by a freshly started receiver, and a frame from the far future cannot lock a
stream out), and, per (sysid, compid, link_id) stream, not seen before inside the sliding anti-replay
window of that width behind the newest accepted timestamp (``ReplayWindow``, RFC 4303 §3.4.3 over
timestamps): fragments reordered within the window are accepted, an exact replay is a
``FrameErrorReason.DUPLICATE``. Senders stamp max(previous + 1, clock) (the MAVLink rule). The clock is
the wall clock (``signing_time_now``) unless a ``clock`` is given: a simulation passes its simulated
time, so "local clock" means simulated time there. Verification is done here, not by pymavlink:
pymavlink's ``check_signature`` stores the timestamp before checking the signature, so one forged frame
with a huge timestamp would lock out the genuine stream. Replay state changes only after a frame has
fully parsed and verified. Without a key, signed frames are accepted unverified (``ParsedFrame.signed``
is False: it means "verified").

Using the dialect with ``pymavlink.mavutil``: call :func:`install_mavutil_dialect` (sets MAVLINK20=1 and
aliases ``channel.dialect.cosim_ncs`` as ``pymavlink.dialects.v20.cosim_ncs``, which is where
``mavutil.set_dialect`` imports dialects from), then
``mavutil.mavlink_connection("udpin:127.0.0.1:PORT", dialect="cosim_ncs")``.
"""
from __future__ import annotations

import enum
import hmac
import math
import os
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from channel import codec, wire
from channel.codec import EncodedPacket
from channel.dialect import cosim_ncs as mav

CONTROLLER_ID = (1, 1)             # (system_id, component_id) of the controller's frames
SENSOR_ID = (2, 1)                 # idem, the sensor's
CHUNK_BYTES = 235                  # = len(SPARSE_CONTROL.data); 20 header bytes + 235 = 255
PLAN_CHUNK_BYTES = 234             # = len(SPARSE_PLAN.data); 21 header bytes + 234 = 255
MAX_HORIZON = 32                   # the longest plan a frame may announce
MAX_STATES = 16                    # = len(PLANT_STATE.x)
HEADER_LEN = wire.HEADER_LEN
SIGNATURE_LEN = wire.SIGNATURE_LEN
REPLAY_WINDOW = 2 * 100_000       # default freshness / anti-replay window: 2 s in 10 us units
MAX_SEEN = 4096                    # timestamps remembered per stream inside its window (bounded memory)
_EPOCH_2015 = 1420070400           # MAVLink signing timestamps count from 2015-01-01 UTC


def _layout(cls, fmt: str) -> tuple[struct.Struct, int, int]:
    """(payload struct, msgid, CRC_EXTRA) of a generated message class; ``fmt`` is its ``unpacker`` format
    with the byte array as one ``s`` field (same bytes, no per-byte ints). Checked against the dialect."""
    if cls.unpacker.format.replace("235B", "235s").replace("234B", "234s") != fmt:
        raise ImportError(f"{cls.msgname}: the dialect's wire layout {cls.unpacker.format} is not {fmt}")
    return struct.Struct(fmt), cls.id, cls.crc_extra


# payload in wire order: k, scale, n_coeffs, n_support, data_bits, basis, index_coding, value_coding,
# value_bits, frag_index, frag_count, data
_CONTROL, _CONTROL_ID, _CONTROL_CRC_EXTRA = _layout(mav.MAVLink_sparse_control_message, "<IfHHHBBBBBB235s")
# SPARSE_PLAN: the same, then horizon, then data
_PLAN, _PLAN_ID, _PLAN_CRC_EXTRA = _layout(mav.MAVLink_sparse_plan_message, "<IfHHHBBBBBBB234s")
# x[16], k, n_states, then the extension plan_first (0: not reported; zero bytes are truncated on the wire)
_STATE, _STATE_ID, _STATE_CRC_EXTRA = _layout(mav.MAVLink_plant_state_message, "<16dIBI")
_unpack_header, _crc16, _build, _pack_control = wire.HEADER.unpack_from, wire.crc16, wire.build, _CONTROL.pack
_unpack_fixed = struct.Struct(_CONTROL.format[:-4]).unpack_from   # the 11 fixed fields of SPARSE_CONTROL
_DATA_AT = HEADER_LEN + struct.calcsize(_CONTROL.format[:-4])      # frame offset of SPARSE_CONTROL.data: 30
_unpack_plan_fixed = struct.Struct(_PLAN.format[:-4]).unpack_from  # the 12 fixed fields of SPARSE_PLAN
_PLAN_DATA_AT = HEADER_LEN + struct.calcsize(_PLAN.format[:-4])    # 31
_BASES, _INDEX_CODINGS, _VALUE_CODINGS = codec.BASES, codec.INDEX_CODINGS, codec.VALUE_CODINGS


class FrameErrorReason(str, enum.Enum):
    LENGTH = "length"
    CRC = "crc"
    UNKNOWN_MESSAGE = "unknown_message"
    BAD_SIGNATURE = "bad_signature"
    UNSIGNED = "unsigned"
    REPLAY = "replay"
    LATE = "late"
    DUPLICATE = "duplicate"
    BAD_FIELD = "bad_field"


class FrameError(ValueError):
    """Rejected datagram: ``reason`` (FrameErrorReason) and the ``field`` that failed."""

    def __init__(self, reason: FrameErrorReason, field: str, detail: str = "") -> None:
        super().__init__(f"{reason.value} ({field}){': ' + detail if detail else ''}")
        self.reason = reason
        self.field = field
        self.detail = detail


@dataclass(frozen=True, init=False)
class ControlFragment:
    """One SPARSE_CONTROL frame: the packet header fields and chunk ``frag_index`` of the data."""
    n_coeffs: int
    basis: str
    index_coding: str
    value_coding: str
    value_bits: int
    n_support: int
    scale: float
    data_bits: int
    frag_index: int
    frag_count: int
    chunk: bytes
    horizon: int = 1                    # SPARSE_PLAN: the periods its plan covers

    def __init__(self, n_coeffs, basis, index_coding, value_coding, value_bits, n_support, scale, data_bits,
                 frag_index, frag_count, chunk, horizon=1) -> None:
        # the fields at once (the generated __init__ of a frozen dataclass sets them one by one, twice as slow)
        self.__dict__.update(n_coeffs=n_coeffs, basis=basis, index_coding=index_coding, value_coding=value_coding,
                             value_bits=value_bits, n_support=n_support, scale=scale, data_bits=data_bits,
                             frag_index=frag_index, frag_count=frag_count, chunk=chunk, horizon=horizon)


@dataclass(frozen=True, init=False)
class ParsedFrame:
    message: str                        # "SPARSE_CONTROL" | "SPARSE_PLAN" | "PLANT_STATE"
    k: int
    system_id: int
    component_id: int
    seq: int
    signed: bool                        # True only if the signature was verified with our key
    link_id: int | None                 # from a verified signature, else None
    timestamp: int | None               # idem
    fragment: ControlFragment | None = None
    x: tuple[float, ...] | None = None  # PLANT_STATE: the n_states valid entries
    plan_first: int | None = None       # PLANT_STATE: the period of the newest plan the plant holds (None: not sent)

    def __init__(self, message, k, system_id, component_id, seq, signed, link_id, timestamp, fragment=None,
                 x=None, plan_first=None) -> None:
        # the fields at once (the generated __init__ of a frozen dataclass sets them one by one, twice as slow)
        self.__dict__.update(message=message, k=k, system_id=system_id, component_id=component_id, seq=seq,
                             signed=signed, link_id=link_id, timestamp=timestamp, fragment=fragment, x=x,
                             plan_first=plan_first)


#: the wall clock read once, with the monotonic clock beside it: signing time = that wall time plus the
#: monotonic time since, so it never steps back within a process whatever the wall clock does
_ANCHOR = (time.time(), time.monotonic())


def signing_time_now() -> int:
    """Current MAVLink signing timestamp (10 us units since 2015-01-01 UTC): the wall clock at this process's
    start, advanced by the monotonic clock (``_ANCHOR``) — a step of the system clock during a run neither
    moves it back (which would lock the link out until the clock caught up) nor forward."""
    wall, mono = _ANCHOR
    return int((wall + (time.monotonic() - mono) - _EPOCH_2015) * 100_000)


def frag_count_for(data_bits: int, chunk: int = CHUNK_BYTES) -> int:
    return max(1, -(-(-(-data_bits // 8)) // chunk))


def install_mavutil_dialect() -> str:
    """Make ``mavutil.mavlink_connection(..., dialect="cosim_ncs")`` use our module; return that name."""
    os.environ["MAVLINK20"] = "1"
    import pymavlink.dialects.v20 as v20
    sys.modules["pymavlink.dialects.v20.cosim_ncs"] = mav
    v20.cosim_ncs = mav
    return "cosim_ncs"


class ReplayWindow:
    """Anti-replay state of one signing stream: the sliding window of RFC 4303 §3.4.3, over timestamps.

    ``top`` is the newest accepted timestamp; a timestamp above it is new; one in (floor, top] is new unless
    it was already accepted (``seen``); one at or below ``floor`` = top − width is refused. At most
    ``MAX_SEEN`` timestamps are remembered: beyond that the floor rises to the oldest one kept, so memory is
    bounded whatever the sender does (a key holder sending > MAX_SEEN frames per window loses reordering
    tolerance, never replay protection).
    """

    def __init__(self, width: int) -> None:
        self.width, self.top, self.floor = int(width), None, None
        self.seen: set[int] = set()

    def refuse(self, ts: int) -> str | None:
        """Why ``ts`` is not acceptable (``"behind"`` the window, ``"duplicate"``), or None."""
        if self.top is None or ts > self.top:
            return None
        if ts <= self.floor:
            return "behind"
        return "duplicate" if ts in self.seen else None

    def commit(self, ts: int) -> None:
        if self.top is None or ts > self.top:
            self.top = ts
        self.floor = max(self.floor or 0, self.top - self.width)
        self.seen.add(ts)
        if len(self.seen) > MAX_SEEN:
            self.seen = {t for t in self.seen if t > self.floor}
            if len(self.seen) > MAX_SEEN // 2:
                keep = sorted(self.seen)[-(MAX_SEEN // 2):]
                self.floor, self.seen = keep[0] - 1, set(keep)


class FrameCodec:
    """Build and parse our MAVLink 2 frames; one instance per (sending or receiving) endpoint.

    ``timestamp`` is the first signing timestamp to use (deterministic, e.g. for golden frames: +1 per
    frame); otherwise each signed frame uses max(previous + 1, ``clock()``). ``clock`` (signing units, 10
    us) is this endpoint's local clock, also for the freshness check of received frames; default the wall
    clock. ``replay_window``: see the module docstring.
    """

    def __init__(self, system_id: int = 1, component_id: int = 1, signing_key: bytes | None = None,
                 link_id: int = 0, timestamp: int | None = None, clock: Callable[[], int] | None = None,
                 replay_window: int = REPLAY_WINDOW) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key: expected 32 bytes, got {len(signing_key)}")
        if not (0 <= system_id <= 255 and 0 <= component_id <= 255 and 0 <= link_id <= 255):
            raise ValueError("system_id, component_id and link_id must be in 0..255")
        self._mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._key = signing_key
        self._link_id = link_id
        if not (isinstance(replay_window, int) and replay_window > 0):
            raise ValueError(f"replay_window={replay_window!r}: expected an int > 0 (10 us units)")
        self._fixed_ts = timestamp is not None
        self._next_ts = 0 if timestamp is None else timestamp
        self.clock = clock or signing_time_now
        self.replay_window = replay_window
        self._streams: dict[tuple[int, int, int], ReplayWindow] = {}

    # ------------------------------------------------------------------------------------------ build
    def _pack(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """One frame (channel/wire.py); the sequence number lives in ``self._mav.seq`` (pymavlink's state
        object, kept so that callers and tests can set the counter as before)."""
        state = self._mav
        if self._key is None:
            frame = _build(msgid, crc_extra, payload, state.seq, state.srcSystem, state.srcComponent)
        else:
            ts = self._next_ts if self._fixed_ts else max(self._next_ts, self.clock())
            frame = _build(msgid, crc_extra, payload, state.seq, state.srcSystem, state.srcComponent,
                           (self._key, self._link_id, ts))
            self._next_ts = ts + 1                 # as pymavlink: the signing timestamp advances by one per frame
        state.seq = (state.seq + 1) % 256
        return frame

    def control_frames(self, k: int, packet: EncodedPacket) -> list[bytes]:
        """SPARSE_CONTROL fragments of ``packet`` for period ``k`` (see the module docstring); SPARSE_PLAN
        fragments for a plan (``packet.horizon`` ≥ 2)."""
        p = packet
        if p.horizon != 1:
            return self._plan_frames(k, p)
        data, data_bits, n_coeffs, n_support, value_bits = p.data, p.data_bits, p.n_coeffs, p.n_support, p.value_bits
        if not 0 <= k < 2**32:
            raise ValueError(f"k={k}: must fit uint32")
        if not 0 <= data_bits < 2**16 or len(data) != -(-data_bits // 8):
            raise ValueError(f"data_bits={data_bits}: must fit uint16 and match len(data)={len(data)}")
        if not (0 <= n_coeffs < 2**16 and 0 <= n_support < 2**16 and 0 <= value_bits < 256):
            raise ValueError("n_coeffs, n_support must fit uint16 and value_bits uint8")
        count = max(1, -(-len(data) // CHUNK_BYTES))    # frag_count_for(data_bits)
        basis, index_coding = _BASES.index(p.basis), _INDEX_CODINGS.index(p.index_coding)
        value_coding, scale, frames = _VALUE_CODINGS.index(p.value_coding), p.scale, []
        for i in range(count):                         # '235s' pads the chunk with zero bytes
            frames.append(self._pack(_CONTROL_ID, _CONTROL_CRC_EXTRA, _pack_control(
                k, scale, n_coeffs, n_support, data_bits, basis, index_coding, value_coding, value_bits, i, count,
                data[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES])))
        return frames

    def _plan_frames(self, k: int, p: EncodedPacket) -> list[bytes]:
        data, data_bits, horizon = p.data, p.data_bits, p.horizon
        if not 0 <= k < 2**32:
            raise ValueError(f"k={k}: must fit uint32")
        if not 2 <= horizon <= MAX_HORIZON:
            raise ValueError(f"horizon={horizon}: a plan covers 2..{MAX_HORIZON} periods")
        if not 0 <= data_bits < 2**16 or len(data) != -(-data_bits // 8):
            raise ValueError(f"data_bits={data_bits}: must fit uint16 and match len(data)={len(data)}; a plan this "
                             "large does not fit a SPARSE_PLAN packet (shorten control.horizon or sparsify)")
        if not (0 <= p.n_coeffs < 2**16 and 0 <= p.n_support < 2**16 and 0 <= p.value_bits < 256):
            raise ValueError("n_coeffs, n_support must fit uint16 and value_bits uint8")
        count = frag_count_for(data_bits, PLAN_CHUNK_BYTES)
        if count > 255:
            raise ValueError(f"data_bits={data_bits}: {count} fragments > 255")
        head = (k, p.scale, p.n_coeffs, p.n_support, data_bits, _BASES.index(p.basis),
                _INDEX_CODINGS.index(p.index_coding), _VALUE_CODINGS.index(p.value_coding), p.value_bits)
        return [self._pack(_PLAN_ID, _PLAN_CRC_EXTRA, _PLAN.pack(
            *head, i, count, horizon, data[i * PLAN_CHUNK_BYTES:(i + 1) * PLAN_CHUNK_BYTES])) for i in range(count)]

    def state_frame(self, k: int, x: np.ndarray, plan_first: int | None = None) -> bytes:
        """PLANT_STATE frame carrying x (float64, at most 16 entries, finite) and, for event-triggered sending,
        the period ``plan_first`` of the newest plan the plant holds (sent as 1 + it; None: the frame without
        the extension, byte for byte)."""
        xs = np.asarray(x, dtype=np.float64).ravel().tolist()
        if not 0 <= k < 2**32:
            raise ValueError(f"k={k}: must fit uint32")
        if len(xs) > MAX_STATES or not all(map(math.isfinite, xs)):
            raise ValueError(f"x: expected at most {MAX_STATES} finite entries, got {len(xs)}")
        if plan_first is not None and not 0 <= plan_first < 2**32 - 1:
            raise ValueError(f"plan_first={plan_first}: must fit uint32 - 1")
        padded = xs + [0.0] * (MAX_STATES - len(xs))
        return self._pack(_STATE_ID, _STATE_CRC_EXTRA,
                          _STATE.pack(*padded, k, len(xs), 0 if plan_first is None else plan_first + 1))

    # ------------------------------------------------------------------------------------------ parse
    def parse(self, datagram: bytes) -> ParsedFrame:
        """Parse exactly one frame; raises only FrameError (never anything else, for any bytes)."""
        buf = bytes(datagram)
        size = len(buf)
        if size < HEADER_LEN + 2:
            raise FrameError(FrameErrorReason.LENGTH, "header", f"{size} bytes < 12")
        magic, mlen, iflags, _cflags, seq, sysid, compid, id_lo, id_hi = _unpack_header(buf)
        if magic != wire.MAGIC_V2:
            raise FrameError(FrameErrorReason.BAD_FIELD, "magic", f"0x{buf[0]:02x}, expected 0xfd")
        if iflags & ~wire.IFLAG_SIGNED:
            raise FrameError(FrameErrorReason.BAD_FIELD, "incompat_flags", f"unknown bits 0x{iflags:02x}")
        signed = iflags == wire.IFLAG_SIGNED
        expected = HEADER_LEN + mlen + 2 + (SIGNATURE_LEN if signed else 0)
        if size != expected:
            raise FrameError(FrameErrorReason.LENGTH, "len", f"datagram {size} bytes, header says {expected}")
        msgid = id_lo | id_hi << 16
        if msgid == _CONTROL_ID:
            layout, crc_extra = _CONTROL, _CONTROL_CRC_EXTRA
        elif msgid == _PLAN_ID:
            layout, crc_extra = _PLAN, _PLAN_CRC_EXTRA
        elif msgid == _STATE_ID:
            layout, crc_extra = _STATE, _STATE_CRC_EXTRA
        else:
            raise FrameError(FrameErrorReason.UNKNOWN_MESSAGE, "msgid", str(msgid))
        if mlen > layout.size:
            raise FrameError(FrameErrorReason.LENGTH, "payload", f"{mlen} > {layout.size} bytes")
        crc_end = HEADER_LEN + mlen
        if _crc16(buf[1:crc_end], crc_extra) != buf[crc_end:crc_end + 2]:
            raise FrameError(FrameErrorReason.CRC, "checksum")

        link_id = ts = None
        if self._key is not None:
            if not signed:
                raise FrameError(FrameErrorReason.UNSIGNED, "incompat_flags", "signing required")
            if not hmac.compare_digest(wire.signature(self._key, buf[:-6]), buf[-6:]):
                raise FrameError(FrameErrorReason.BAD_SIGNATURE, "signature")
            link_id, ts = buf[-13], int.from_bytes(buf[-12:-6], "little")
            self._check_fresh(self._streams.get((sysid, compid, link_id)), ts)

        if layout is _CONTROL:
            k, fragment = _fragment(buf, crc_end)
            frame = ParsedFrame("SPARSE_CONTROL", k, sysid, compid, seq, ts is not None, link_id, ts, fragment)
        elif layout is _PLAN:
            k, fragment = _fragment(buf, crc_end, plan=True)
            frame = ParsedFrame("SPARSE_PLAN", k, sysid, compid, seq, ts is not None, link_id, ts, fragment)
        else:
            values = layout.unpack(buf[HEADER_LEN:crc_end].ljust(layout.size, b"\0"))
            frame = ParsedFrame("PLANT_STATE", values[16], sysid, compid, seq, ts is not None, link_id, ts,
                                None, _state(values[17], values[:16]), values[18] - 1 if values[18] else None)
        if ts is not None:
            self._streams.setdefault((sysid, compid, link_id), ReplayWindow(self.replay_window)).commit(ts)
        return frame

    def _check_fresh(self, window: ReplayWindow | None, ts: int) -> None:
        """Called on a verified signature only: a timestamp older than the window is a genuine frame that came
        too late to be taken (LATE: delayed past the window, or replayed after it — not taken either way);
        one ahead of the window is refused (REPLAY: no genuine clock is that far ahead)."""
        now, w = self.clock(), self.replay_window
        if ts < now - w:
            raise FrameError(FrameErrorReason.LATE, "timestamp", f"{ts} is {(now - ts) / 1e5:.6g} s behind the local "
                             f"clock, older than the {w / 1e5:g} s window")
        if ts > now + w:
            raise FrameError(FrameErrorReason.REPLAY, "timestamp", f"{ts} is {(ts - now) / 1e5:.6g} s ahead of the "
                             f"local clock, beyond the {w / 1e5:g} s window")
        why = window.refuse(ts) if window is not None else None
        if why == "duplicate":
            raise FrameError(FrameErrorReason.DUPLICATE, "timestamp", f"{ts} already accepted on this stream")
        if why is not None:
            raise FrameError(FrameErrorReason.LATE, "timestamp", f"{ts} is behind this stream's window "
                             f"(newest {window.top})")


def _enum(table: tuple[str, ...], value: int, field: str) -> str:
    if value >= len(table):
        raise FrameError(FrameErrorReason.BAD_FIELD, field, f"id {value} not in 0..{len(table) - 1}")
    return table[value]


def _fragment(buf: bytes, crc_end: int, plan: bool = False) -> tuple[int, ControlFragment]:
    """(k, the fragment) of the SPARSE_CONTROL payload ``buf[HEADER_LEN:crc_end]`` (``_CONTROL`` layout; bytes
    past crc_end read as zero), checked in this order: frag_count, frag_index, data, scale, basis, index_coding,
    value_coding. Only the 20 fixed bytes are unpacked; the chunk is sliced from the frame.  ``plan``: the
    SPARSE_PLAN layout, whose ``horizon`` is checked first (2..MAX_HORIZON)."""
    unpack, data_at, chunk_bytes = (_unpack_plan_fixed, _PLAN_DATA_AT, PLAN_CHUNK_BYTES) if plan else \
        (_unpack_fixed, _DATA_AT, CHUNK_BYTES)
    if crc_end >= data_at:
        fields = unpack(buf, HEADER_LEN)
    else:                                              # truncated inside the fixed fields
        fields = unpack(buf[HEADER_LEN:crc_end].ljust(data_at - HEADER_LEN, b"\0"))
    horizon = 1
    if plan:
        *fields, horizon = fields
        if not 2 <= horizon <= MAX_HORIZON:
            raise FrameError(FrameErrorReason.BAD_FIELD, "horizon", f"{horizon}, a plan covers 2..{MAX_HORIZON} periods")
    k, scale, n_coeffs, n_support, data_bits, basis, index_coding, value_coding, value_bits, index, count = fields
    n_bytes = -(-data_bits // 8)
    if count != max(1, -(-n_bytes // chunk_bytes)):   # frag_count_for(data_bits)
        raise FrameError(FrameErrorReason.BAD_FIELD, "frag_count",
                         f"{count}, data_bits={data_bits} needs {frag_count_for(data_bits, chunk_bytes)}")
    if index >= count:
        raise FrameError(FrameErrorReason.BAD_FIELD, "frag_index", f"{index} >= frag_count {count}")
    size = min(chunk_bytes, n_bytes - index * chunk_bytes)
    end = data_at + size                               # bytes sent after the chunk must be zero
    if end < crc_end and buf.count(0, end, crc_end) != crc_end - end:
        raise FrameError(FrameErrorReason.BAD_FIELD, "data", f"nonzero bytes after the {size}-byte chunk")
    if not math.isfinite(scale):
        raise FrameError(FrameErrorReason.BAD_FIELD, "scale", "not finite")
    if basis >= len(_BASES) or index_coding >= len(_INDEX_CODINGS) or value_coding >= len(_VALUE_CODINGS):
        _enum(_BASES, basis, "basis")                  # the first of them that is out of range raises
        _enum(_INDEX_CODINGS, index_coding, "index_coding")
        _enum(_VALUE_CODINGS, value_coding, "value_coding")
    chunk = buf[data_at:min(end, crc_end)]
    return k, ControlFragment(n_coeffs, _BASES[basis], _INDEX_CODINGS[index_coding], _VALUE_CODINGS[value_coding],
                              value_bits, n_support, scale, data_bits, index, count,
                              chunk if len(chunk) == size else chunk.ljust(size, b"\0"), horizon)   # zeros back


def _state(n: int, x: tuple[float, ...]) -> tuple[float, ...]:
    if n > MAX_STATES:
        raise FrameError(FrameErrorReason.BAD_FIELD, "n_states", f"{n} > {MAX_STATES}")
    if any(x[n:]) or not all(map(math.isfinite, x[:n])):
        raise FrameError(FrameErrorReason.BAD_FIELD, "x", "non-finite entry or nonzero entry past n_states")
    return x[:n]
