"""MAVLink 2 framing of codec packets and plant states (dialect channel/dialect/cosim_ncs.xml).

Frame = 10-byte header (0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid[3]) + payload
(trailing zero bytes truncated, MAVLink 2) + CRC-16/MCRF4XX over header[1:] + payload + crc_extra
[+ 13-byte signature: link_id, 48-bit timestamp (10 us units), sig = sha256(key + frame[:-6])[:6]].
Each UDP datagram carries exactly one frame and is parsed on its own (no stream parser state), so a
corrupt datagram can never swallow the next one.

SPARSE_CONTROL fragment layout: the codec's ``data`` (ceil(data_bits/8) bytes) is cut into chunks of
``CHUNK_BYTES`` = 235 (the largest that keeps the payload within 255 bytes); frag_count =
max(1, ceil(len(data)/235)); fragment i carries bytes [235 i, 235 (i+1)) and repeats every header
field, so the receiver checks that all fragments agree. The chunk length is implied by data_bits, so
wire truncation of trailing zeros loses nothing; bytes beyond it must be zero.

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
import hashlib
import hmac
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from channel import codec
from channel.codec import EncodedPacket
from channel.dialect import cosim_ncs as mav

CONTROLLER_ID = (1, 1)             # (system_id, component_id) of the controller's frames
SENSOR_ID = (2, 1)                 # idem, the sensor's
CHUNK_BYTES = 235                  # = len(SPARSE_CONTROL.data); 20 header bytes + 235 = 255
MAX_STATES = 16                    # = len(PLANT_STATE.x)
HEADER_LEN = 10
SIGNATURE_LEN = 13
REPLAY_WINDOW = 2 * 100_000       # default freshness / anti-replay window: 2 s in 10 us units
MAX_SEEN = 4096                    # timestamps remembered per stream inside its window (bounded memory)
_EPOCH_2015 = 1420070400           # MAVLink signing timestamps count from 2015-01-01 UTC
_MESSAGES = {cls.id: cls for cls in (mav.MAVLink_sparse_control_message, mav.MAVLink_plant_state_message)}


class FrameErrorReason(str, enum.Enum):
    LENGTH = "length"
    CRC = "crc"
    UNKNOWN_MESSAGE = "unknown_message"
    BAD_SIGNATURE = "bad_signature"
    UNSIGNED = "unsigned"
    REPLAY = "replay"
    DUPLICATE = "duplicate"
    BAD_FIELD = "bad_field"


class FrameError(ValueError):
    """Rejected datagram: ``reason`` (FrameErrorReason) and the ``field`` that failed."""

    def __init__(self, reason: FrameErrorReason, field: str, detail: str = "") -> None:
        super().__init__(f"{reason.value} ({field}){': ' + detail if detail else ''}")
        self.reason = reason
        self.field = field
        self.detail = detail


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class ParsedFrame:
    message: str                        # "SPARSE_CONTROL" | "PLANT_STATE"
    k: int
    system_id: int
    component_id: int
    seq: int
    signed: bool                        # True only if the signature was verified with our key
    link_id: int | None                 # from a verified signature, else None
    timestamp: int | None               # idem
    fragment: ControlFragment | None = None
    x: tuple[float, ...] | None = None  # PLANT_STATE: the n_states valid entries


def signing_time_now() -> int:
    """Current MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - _EPOCH_2015) * 100_000)


def frag_count_for(data_bits: int) -> int:
    return max(1, -(-(-(-data_bits // 8)) // CHUNK_BYTES))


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
    def _pack(self, msg) -> bytes:
        sig = self._mav.signing
        if self._key is not None:
            ts = self._next_ts if self._fixed_ts else max(self._next_ts, self.clock())
            sig.secret_key, sig.link_id, sig.timestamp, sig.sign_outgoing = self._key, self._link_id, ts, True
        frame = msg.pack(self._mav)
        if self._key is not None:
            self._next_ts = sig.timestamp          # pymavlink advanced it by one
        self._mav.seq = (self._mav.seq + 1) % 256
        return frame

    def control_frames(self, k: int, packet: EncodedPacket) -> list[bytes]:
        """SPARSE_CONTROL fragments of ``packet`` for period ``k`` (see the module docstring)."""
        p = packet
        if not 0 <= k < 2**32:
            raise ValueError(f"k={k}: must fit uint32")
        if not 0 <= p.data_bits < 2**16 or len(p.data) != -(-p.data_bits // 8):
            raise ValueError(f"data_bits={p.data_bits}: must fit uint16 and match len(data)={len(p.data)}")
        if not (0 <= p.n_coeffs < 2**16 and 0 <= p.n_support < 2**16 and 0 <= p.value_bits < 256):
            raise ValueError("n_coeffs, n_support must fit uint16 and value_bits uint8")
        count = frag_count_for(p.data_bits)
        header = (k, p.n_coeffs, codec.BASES.index(p.basis), codec.INDEX_CODINGS.index(p.index_coding),
                  codec.VALUE_CODINGS.index(p.value_coding), p.value_bits, p.n_support, p.scale, p.data_bits)
        frames = []
        for i in range(count):
            chunk = p.data[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES].ljust(CHUNK_BYTES, b"\0")
            frames.append(self._pack(self._mav.sparse_control_encode(*header, i, count, chunk)))
        return frames

    def state_frame(self, k: int, x: np.ndarray) -> bytes:
        """PLANT_STATE frame carrying x (float64, at most 16 entries, finite)."""
        x = np.asarray(x, dtype=np.float64).ravel()
        if not 0 <= k < 2**32:
            raise ValueError(f"k={k}: must fit uint32")
        if x.size > MAX_STATES or not np.all(np.isfinite(x)):
            raise ValueError(f"x: expected at most {MAX_STATES} finite entries, got {x.size}")
        padded = np.zeros(MAX_STATES)
        padded[:x.size] = x
        return self._pack(self._mav.plant_state_encode(k, x.size, padded.tolist()))

    # ------------------------------------------------------------------------------------------ parse
    def parse(self, datagram: bytes) -> ParsedFrame:
        """Parse exactly one frame; raises only FrameError (never anything else, for any bytes)."""
        buf = bytes(datagram)
        if len(buf) < HEADER_LEN + 2:
            raise FrameError(FrameErrorReason.LENGTH, "header", f"{len(buf)} bytes < 12")
        if buf[0] != mav.PROTOCOL_MARKER_V2:
            raise FrameError(FrameErrorReason.BAD_FIELD, "magic", f"0x{buf[0]:02x}, expected 0xfd")
        mlen, iflags, _cflags, seq, sysid, compid = buf[1:7]
        msgid = int.from_bytes(buf[7:10], "little")
        if iflags & ~mav.MAVLINK_IFLAG_SIGNED:
            raise FrameError(FrameErrorReason.BAD_FIELD, "incompat_flags", f"unknown bits 0x{iflags:02x}")
        signed = bool(iflags & mav.MAVLINK_IFLAG_SIGNED)
        expected = HEADER_LEN + mlen + 2 + (SIGNATURE_LEN if signed else 0)
        if len(buf) != expected:
            raise FrameError(FrameErrorReason.LENGTH, "len", f"datagram {len(buf)} bytes, header says {expected}")
        cls = _MESSAGES.get(msgid)
        if cls is None:
            raise FrameError(FrameErrorReason.UNKNOWN_MESSAGE, "msgid", str(msgid))
        if mlen > cls.unpacker.size:
            raise FrameError(FrameErrorReason.LENGTH, "payload", f"{mlen} > {cls.unpacker.size} bytes")
        crc_end = HEADER_LEN + mlen
        crc = mav.x25crc(buf[1:crc_end])
        crc.accumulate(bytes([cls.crc_extra]))
        if crc.crc != int.from_bytes(buf[crc_end:crc_end + 2], "little"):
            raise FrameError(FrameErrorReason.CRC, "checksum")

        link_id = ts = None
        if self._key is not None:
            if not signed:
                raise FrameError(FrameErrorReason.UNSIGNED, "incompat_flags", "signing required")
            good = hashlib.sha256(self._key + buf[:-6]).digest()[:6]
            if not hmac.compare_digest(good, buf[-6:]):
                raise FrameError(FrameErrorReason.BAD_SIGNATURE, "signature")
            link_id, ts = buf[-13], int.from_bytes(buf[-12:-6], "little")
            self._check_fresh(self._streams.get((sysid, compid, link_id)), ts)

        values = cls.unpacker.unpack(buf[HEADER_LEN:crc_end].ljust(cls.unpacker.size, b"\0"))
        fields = dict(zip(cls.ordered_fieldnames, _group(values, cls)))
        if cls is mav.MAVLink_sparse_control_message:
            frame = ParsedFrame("SPARSE_CONTROL", fields["k"], sysid, compid, seq, ts is not None, link_id, ts,
                                fragment=_fragment(fields))
        else:
            frame = ParsedFrame("PLANT_STATE", fields["k"], sysid, compid, seq, ts is not None, link_id, ts,
                                x=_state(fields))
        if ts is not None:
            self._streams.setdefault((sysid, compid, link_id), ReplayWindow(self.replay_window)).commit(ts)
        return frame

    def _check_fresh(self, window: ReplayWindow | None, ts: int) -> None:
        now, w = self.clock(), self.replay_window
        if ts < now - w or ts > now + w:
            raise FrameError(FrameErrorReason.REPLAY, "timestamp", f"{ts} is {(ts - now) / 1e5:+.6g} s from the "
                             f"local clock, outside the ±{w / 1e5:g} s window")
        why = window.refuse(ts) if window is not None else None
        if why == "duplicate":
            raise FrameError(FrameErrorReason.DUPLICATE, "timestamp", f"{ts} already accepted on this stream")
        if why is not None:
            raise FrameError(FrameErrorReason.REPLAY, "timestamp", f"{ts} is behind this stream's window "
                             f"(newest {window.top})")


def _group(values: tuple, cls) -> list:
    """Regroup struct.unpack output (arrays flattened) per field in wire order (``cls.lengths``)."""
    out, i = [], 0
    for n in cls.lengths:       # our messages have no 1-element arrays, so n == 1 means a scalar
        out.append(values[i] if n == 1 else values[i:i + n])
        i += n
    return out


def _enum(table: tuple[str, ...], value: int, field: str) -> str:
    if value >= len(table):
        raise FrameError(FrameErrorReason.BAD_FIELD, field, f"id {value} not in 0..{len(table) - 1}")
    return table[value]


def _fragment(f: dict) -> ControlFragment:
    count, index, data_bits = f["frag_count"], f["frag_index"], f["data_bits"]
    if count != frag_count_for(data_bits):
        raise FrameError(FrameErrorReason.BAD_FIELD, "frag_count",
                         f"{count}, data_bits={data_bits} needs {frag_count_for(data_bits)}")
    if index >= count:
        raise FrameError(FrameErrorReason.BAD_FIELD, "frag_index", f"{index} >= frag_count {count}")
    size = min(CHUNK_BYTES, -(-data_bits // 8) - index * CHUNK_BYTES)
    data = bytes(f["data"])
    if any(data[size:]):
        raise FrameError(FrameErrorReason.BAD_FIELD, "data", f"nonzero bytes after the {size}-byte chunk")
    if not np.isfinite(f["scale"]):
        raise FrameError(FrameErrorReason.BAD_FIELD, "scale", "not finite")
    return ControlFragment(
        n_coeffs=f["n_coeffs"], basis=_enum(codec.BASES, f["basis"], "basis"),
        index_coding=_enum(codec.INDEX_CODINGS, f["index_coding"], "index_coding"),
        value_coding=_enum(codec.VALUE_CODINGS, f["value_coding"], "value_coding"),
        value_bits=f["value_bits"], n_support=f["n_support"], scale=f["scale"], data_bits=data_bits,
        frag_index=index, frag_count=count, chunk=data[:size])


def _state(f: dict) -> tuple[float, ...]:
    n, x = f["n_states"], f["x"]
    if n > MAX_STATES:
        raise FrameError(FrameErrorReason.BAD_FIELD, "n_states", f"{n} > {MAX_STATES}")
    if any(x[n:]) or not all(np.isfinite(x[:n])):
        raise FrameError(FrameErrorReason.BAD_FIELD, "x", "non-finite entry or nonzero entry past n_states")
    return tuple(x[:n])
