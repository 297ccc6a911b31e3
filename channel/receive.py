"""The one receive path for datagrams from an untrusted wire: parse → authenticate → check → reassemble
→ decode → classify. Used by the single-process channel (``cosim.network.channel``) and by both HIL nodes.

Per datagram (``Receiver.feed``), in order of cost, so nothing that cannot be ours costs more than a
header's worth of work:

1. **source** — if the receiver knows its peer's UDP address, a datagram from elsewhere is ``foreign``;
2. **frame** — ``FrameCodec.parse``: length, CRC, signature and freshness/replay (signed);
   a failure is ``rejected(<reason>(<field>))``; a signed replay inside the window is a ``duplicate``;
3. **message and peer** — the expected message, from the expected (system id, component id);
   another sender's frame is ``foreign(peer_id)``;
4. **copy** — an unsigned datagram equal to one already taken is a ``duplicate`` (digests of the
   current window, bounded);
5. **period** — k below the window is ``late``, above it ``rejected(future_period)`` (the owner sets
   the window: the control receiver accepts only the period being decided, the controller's state
   receiver the periods that can have begun);
6. **header** — ``codec.header_error`` against this receiver's plan length H, N, basis and codec (control) or
   ``n_states`` (state): ``rejected(header(<field>))`` before any data is reassembled or decoded;
7. **reassembly** — fragments of k are kept per header as competing candidates (``Reassembler``,
   bounded), so a spoofed fragment cannot poison the genuine packet; the first candidate that completes
   *and decodes* is the period's packet (``complete``); a complete candidate that fails to decode is
   ``rejected(codec(<field>))``; a fragment of a period already complete, or one the reassembler does
   not keep (its bytes are there already, or its index holds ``MAX_VARIANTS`` others), is ``ignored``.

Nothing raises: a bad datagram is a counted outcome. ``counts``/``rejected_by``/``foreign_by`` tally every
datagram fed; a fragment first counted ``accepted`` whose packet then failed to decode (and that is in no
packet that decoded, and still held: not evicted by a flood) moves to ``rejected`` when the period is
closed (``close`` returns those tags). Memory per period is bounded by what the Reassembler holds.
"""
from __future__ import annotations

import hashlib
import itertools
import operator
from dataclasses import dataclass
from typing import Any

import numpy as np

from channel.codec import CodecConfig, CodecError, EncodedPacket, decode, header_error
from channel.framing import ControlFragment, FrameCodec, FrameError, FrameErrorReason, ParsedFrame

OUTCOMES = ("complete", "accepted", "ignored", "late", "duplicate", "rejected", "foreign")
MAX_CANDIDATES = 4      # competing headers kept per period
MAX_VARIANTS = 3        # distinct chunks kept per fragment index of one header
MAX_TRIES = 8           # decode attempts per arriving fragment (bounded work per datagram)
MAX_DIGESTS = 4096      # unsigned datagrams remembered for copy detection
_HEADER_FIELDS = tuple(f for f in ControlFragment.__dataclass_fields__ if f not in ("frag_index", "chunk"))
_header_of = operator.attrgetter(*_HEADER_FIELDS)      # fragment -> the tuple of its header fields


@dataclass(frozen=True)
class Expected:
    """What a receiver takes: one message type from one peer, of one shape."""
    message: str                                   # "SPARSE_CONTROL" | "PLANT_STATE"
    peer: tuple[int, int]                          # (system_id, component_id) of the sender
    n_coeffs: int | None = None                    # SPARSE_CONTROL: N, basis and codec of the sender
    basis: str | None = None
    codec: CodecConfig | None = None
    n_states: int | None = None                    # PLANT_STATE: length of x
    source: tuple[str, int] | None = None          # the peer's UDP address, if known
    horizon: int = 1                               # SPARSE_CONTROL: plans of H ≥ 2 come as SPARSE_PLAN, only

    @property
    def wire_message(self) -> str:
        """The message taken on the wire: SPARSE_PLAN for plans, else ``message``."""
        return "SPARSE_PLAN" if self.message == "SPARSE_CONTROL" and self.horizon > 1 else self.message

    def __post_init__(self) -> None:
        if self.message == "SPARSE_CONTROL" and None in (self.n_coeffs, self.basis, self.codec):
            raise ValueError("Expected(SPARSE_CONTROL) needs n_coeffs, basis and codec")
        if self.message == "PLANT_STATE" and self.n_states is None:
            raise ValueError("Expected(PLANT_STATE) needs n_states")


@dataclass(frozen=True)
class Outcome:
    kind: str                                      # one of OUTCOMES
    reason: str | None = None                      # rejected / foreign: why
    frame: ParsedFrame | None = None               # the parsed frame (late states are still useful)
    value: np.ndarray | None = None                # complete: θ̂[k]; an accepted or late state: x


# ---------------------------------------------------------------------------------------- reassembly
class _Candidate:
    __slots__ = ("header", "count", "variants", "order")

    def __init__(self, header: tuple, count: int, order: int = 0) -> None:
        self.header, self.count, self.order = header, count, order
        self.variants: dict[int, list[tuple[bytes, Any, int]]] = {}   # index → [(chunk, tag, seq)]

    @property
    def size(self) -> int:
        return sum(len(v) for v in self.variants.values())


class Reassembler:
    """SPARSE_CONTROL fragments of one period k → the candidate packets they complete.

    Fragments are grouped by their header (every field but the index and the chunk); per header and
    index up to ``MAX_VARIANTS`` distinct chunks are kept. ``add`` returns (stored, offered): whether the
    fragment was kept (not when its chunk is already there, or its index holds ``MAX_VARIANTS`` already),
    and, when it makes a header complete or adds a variant to a complete header, the packets it makes
    possible (each with the tags of its fragments), at most ``MAX_TRIES``: first those whose MAVLink sequence numbers run consecutively
    (one sender numbers a packet's fragments so; a forger does not know the counter — a heuristic for the
    unsigned case, signing is the protection), then the oldest variants first. At most ``MAX_CANDIDATES`` headers are kept:
    a new one evicts the one holding the fewest fragments (the oldest of those). ``reset(k)`` starts a new period.

    What this withstands unsigned, exactly: datagrams from any other address never get here (the source
    check), and a one-fragment packet completes at once, so only a *fragmented* packet can be poisoned, and
    only by someone who can send from the controller's address (a raw socket on the host, or a spoofing hop):
    ``MAX_VARIANTS`` forged variants of an index sent before the genuine fragment keep it out, and
    ``MAX_CANDIDATES`` one-fragment forged headers sent between two genuine fragments evict the genuine
    candidate (it is the oldest of those with the fewest fragments).  No eviction rule holds against a sender
    who can forge the peer's address and mimic its stream; signing does (a forged fragment never passes the
    signature), and ``cosim hil`` refuses ``--insecure`` with a codec that can fragment unless it is given twice.
    """

    def __init__(self) -> None:
        self.k: int | None = None
        self._cands: list[_Candidate] = []
        self._serial = itertools.count()
        self.evicted = 0
        self._evicted_tags: list[Any] = []

    def reset(self, k: int) -> None:
        self.k, self._cands, self._evicted_tags = k, [], []

    def take_evicted(self) -> list[Any]:
        """Tags of the fragments dropped with evicted candidates since the last call."""
        out, self._evicted_tags = self._evicted_tags, []
        return out

    def add(self, frame: ParsedFrame, tag: Any = None) -> tuple[bool, list[tuple[EncodedPacket, tuple]]]:
        frag = frame.fragment
        if frag is None or frame.k != self.k:
            raise ValueError(f"Reassembler.add: expected a SPARSE_CONTROL fragment of k={self.k}")
        header = _header_of(frag)
        for cand in self._cands:                   # (loops, not generators: a packet is mostly one fragment)
            if cand.header == header:
                break
        else:
            if len(self._cands) >= MAX_CANDIDATES:
                gone = min(self._cands, key=lambda c: (c.size, c.order))
                self._cands.remove(gone)
                self._evicted_tags += [v[1] for slot in gone.variants.values() for v in slot]
                self.evicted += 1
            cand = _Candidate(header, frag.frag_count, order=next(self._serial))
            self._cands.append(cand)
        slot = cand.variants.setdefault(frag.frag_index, [])
        if len(slot) >= MAX_VARIANTS:
            return False, []
        for v in slot:
            if v[0] == frag.chunk:
                return False, []
        slot.append((frag.chunk, tag, frame.seq))
        if len(cand.variants) < cand.count:
            return True, []
        if cand.count == 1:                        # one fragment: the new variant is the one combination
            return True, [(_packet(frag, bytes(frag.chunk)), (tag,))]
        # the combinations that use the new variant (the others were tried when they completed)
        axes = [[slot[-1]] if i == frag.frag_index else cand.variants[i] for i in range(cand.count)]
        combos = list(itertools.islice(itertools.product(*axes), MAX_TRIES * MAX_TRIES))
        combos.sort(key=lambda c: -sum((b[2] - a[2]) % 256 == 1 for a, b in zip(c, c[1:])))  # stable
        return True, [(_packet(frag, b"".join(v[0] for v in combo)), tuple(v[1] for v in combo))
                      for combo in combos[:MAX_TRIES]]


def _packet(frag: ControlFragment, data: bytes) -> EncodedPacket:
    """The packet of ``frag``'s header with the reassembled ``data``."""
    return EncodedPacket(frag.n_coeffs, frag.basis, frag.index_coding, frag.value_coding, frag.value_bits, frag.scale,
                         frag.n_support, data, frag.data_bits, horizon=frag.horizon)


# ---------------------------------------------------------------------------------------- the receiver
class Receiver:
    """Classify every datagram (module docstring); hold the period window and its reassembly."""

    def __init__(self, expected: Expected, signing_key: bytes | None = None, clock=None,
                 replay_window: int | None = None) -> None:
        self.expected = expected
        kw = {} if replay_window is None else {"replay_window": int(replay_window)}
        self._rx = FrameCodec(*expected.peer, signing_key=signing_key, clock=clock, **kw)
        self.lo, self.hi, self.open = 0, -1, False
        self.reassembler = Reassembler()
        self.theta_hat: np.ndarray | None = None
        self._digests: dict[bytes, None] = {}
        self._tags: dict[Any, str] = {}                 # accepted fragments of the period: tag → state
        self.counts = dict.fromkeys(OUTCOMES, 0)
        self.rejected_by: dict[str, int] = {}
        self.foreign_by: dict[str, int] = {}
        self._serial = itertools.count()

    # ------------------------------------------------------------------------------ period window
    def window(self, lo: int, hi: int) -> None:
        """Accept periods lo..hi (PLANT_STATE receivers)."""
        self.lo, self.hi, self.open = lo, hi, True

    def begin(self, k: int) -> None:
        """Decide period k (SPARSE_CONTROL): only k is accepted, until ``close``."""
        self.lo = self.hi = k
        self.open, self.theta_hat = True, None
        self.reassembler.reset(k)
        self._tags = {}

    def close(self) -> tuple[np.ndarray | None, dict[Any, str]]:
        """End period k: (θ̂[k] or None, {tag: "codec(<field>)"} of fragments whose packet failed to decode and
        that are in no packet that decoded — they move from accepted to rejected)."""
        self.open = False
        revised = {t: why for t, why in self._tags.items() if why != "accepted" and why != "used"}
        for why in revised.values():
            self.counts["accepted"] -= 1
            self._count("rejected", why)
        self._tags = {}
        return self.theta_hat, revised

    # ------------------------------------------------------------------------------ per datagram
    def _count(self, kind: str, reason: str | None = None) -> None:
        self.counts[kind] += 1
        if kind == "rejected":
            self.rejected_by[reason] = self.rejected_by.get(reason, 0) + 1
        elif kind == "foreign":
            self.foreign_by[reason] = self.foreign_by.get(reason, 0) + 1

    def _out(self, kind: str, reason: str | None = None, frame=None, value=None) -> Outcome:
        self._count(kind, reason)
        return Outcome(kind, reason, frame, value)

    def feed(self, data: bytes, source: tuple[str, int] | None = None, tag: Any = None) -> Outcome:
        """Classify one datagram (never raises). ``source``: its UDP sender; ``tag``: the caller's id for it."""
        e = self.expected
        if e.source is not None and source is not None and tuple(source) != tuple(e.source):
            return self._out("foreign", "source")
        try:
            frame = self._rx.parse(data)
        except FrameError as err:
            if err.reason is FrameErrorReason.DUPLICATE:
                return self._out("duplicate")
            if err.reason is FrameErrorReason.LATE:     # a verified signature, a timestamp past the window
                return self._out("late", "timestamp")
            return self._out("rejected", f"{err.reason.value}({err.field})")
        if frame.message != e.wire_message:
            return self._out("rejected", "unexpected_message")
        if (frame.system_id, frame.component_id) != e.peer:
            return self._out("foreign", "peer_id")
        if not frame.signed:
            digest = hashlib.blake2b(bytes(data), digest_size=16).digest()
            if digest in self._digests:
                return self._out("duplicate")
            self._digests[digest] = None
            if len(self._digests) > MAX_DIGESTS:
                del self._digests[next(iter(self._digests))]
        if frame.k < self.lo or (not self.open and frame.k <= self.hi):
            return self._out("late", frame=frame, value=self._state(frame))
        if frame.k > self.hi:
            return self._out("rejected", "future_period")
        if e.message == "PLANT_STATE":
            if len(frame.x) != e.n_states:
                return self._out("rejected", "header(n_states)")
            return self._out("accepted", frame=frame, value=self._state(frame))
        bad = header_error(frame.fragment, e.n_coeffs, e.basis, e.codec, e.horizon)
        if bad is not None:
            return self._out("rejected", f"header({bad.field})")
        if self.theta_hat is not None:
            return self._out("ignored", frame=frame)
        return self._reassemble(frame, next(self._serial) if tag is None else tag)

    @staticmethod
    def _state(frame: ParsedFrame) -> np.ndarray | None:
        return None if frame.x is None else np.array(frame.x, dtype=np.float64)

    def _reassemble(self, frame: ParsedFrame, tag: Any) -> Outcome:
        stored, offered = self.reassembler.add(frame, tag)
        for gone in self.reassembler.take_evicted():   # bounded: only fragments the reassembler holds
            self._tags.pop(gone, None)
        if not stored:                                 # its bytes are there already, or its index is full
            return self._out("ignored", frame=frame)
        self._tags[tag] = "accepted"
        failed = None
        for packet, tags in offered:
            try:
                theta_hat = decode(packet)
            except CodecError as err:
                failed = f"codec({err.field})"
                for t in tags:
                    if self._tags.get(t) == "accepted":
                        self._tags[t] = failed
                continue
            for t in tags:
                self._tags[t] = "used"
            self.theta_hat = theta_hat
            self._count("complete")
            return Outcome("complete", frame=frame, value=theta_hat)
        if failed is not None and self._tags[tag] == failed:
            del self._tags[tag]                        # this datagram's own fate is final: rejected
            return self._out("rejected", failed)
        self._count("accepted")
        return Outcome("accepted", frame=frame)

    def summary(self) -> dict[str, Any]:
        return {**self.counts, "rejected_by": dict(self.rejected_by), "foreign_by": dict(self.foreign_by),
                "evicted_candidates": self.reassembler.evicted}
