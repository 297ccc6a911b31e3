"""A bounded, deterministic UDP adversary for robustness tests of our MAVLink 2 nodes (loopback only).

It sends real datagrams on 127.0.0.0/8 to one or more nodes (controller, plant/sensor, forwarder) and
counts what it sent; it never reads replies. Everything is drawn from ``random.Random`` seeded with
(seed, target, kind), so a seed gives the same bytes every run -- except the k fields, which follow the
attacker's guess of the current period, ``k = k0 + floor((now - start) / period_wall_s)`` (inexact by
design; a huge ``period_wall_s`` pins it to ``k0``).

Kinds (``--kinds``, default all; each is a generator, cycled round-robin per target, one datagram a turn):
    random             random bytes, length 1..300; half of them look like a frame (0xFD, consistent
                       len, our msgid) -- never a valid one
    truncated          a well-formed frame cut short (LENGTH), then one with a payload/CRC byte flipped (CRC)
    control_future     SPARSE_CONTROL, all fragments, k = current+1..current+5
    control_past       idem, k = current-50..current-1 (0 while the guess is 0)
    control_huge_k     idem, k = 2**32-1
    control_current    idem for k = current-1..current+1, fragment 0 only (a poisoning attempt)
    control_wrong_n    one fragment, n_coeffs != --n-coeffs: a real packet with N = 65535, headers claiming
                       a huge n_support (bitmap) or a layout-consistent enumerative index over n = 65535
                       (decode amplification), and other wrong N (N+1, N-1, 2N+1, 0)
    control_oversized  data_bits = 65535 (frag_count 35, random fragment, parses), frag_count = 255 and
                       frag_index = 255 (uint8 maxima, rejected as BAD_FIELD)
    state_future, state_past, state_huge_k
                       PLANT_STATE with --n-states plausible entries, k as for control_*
    state_wrong_n      n_states = 16, n_states+1 or n_states-1 (never the expected one)
    state_nonfinite    NaN / +-inf / signalling-NaN bit patterns in x (struct-packed, valid CRC)
    spoofed_ids        plausible SPARSE_CONTROL and PLANT_STATE from other ids (3, 1) and (4, 1)
    replay             resend the datagrams of ``--replay-from`` (hex, one a line); skipped without a file
Well-formed kinds (control_*, state_*, spoofed_ids) carry a valid CRC and are unsigned, or signed with a
wrong random key (random link id and timestamp, some near 2**48) with ``--signed-forgeries``. Well-formed
kinds claim the genuine sender's ids (controller (1, 1), sensor (2, 1)), so they reach every check a
receiver makes; spoofed_ids sends plausible traffic from other ids, random and truncated a random
attacker sysid/compid (sysid >= 3). Control payloads are random sparse theta
encoded by the real codec (``CodecConfig()``) for ``--n-coeffs`` / ``--basis``.

Bounds: stops after ``count`` datagrams (sends attempted), ``duration_s`` or ``stop``, whichever comes first;
``rate_hz`` paces sends on a fixed schedule (0 = as fast as possible). Send errors (ECONNREFUSED, ENOBUFS...)
are counted, never raised. Targets must be IPv4 loopback (``localhost`` means 127.0.0.1).

Example::

    python -m channel.attack --target 127.0.0.1:14551 --target 127.0.0.1:14552 --n-coeffs 101 \\
        --basis complex --n-states 2 --count 2000 --duration 20 --rate 100 --seed 1 --period-wall 0.1
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import random
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from channel import codec
from channel.address import loopback, parse_address
from channel.codec import CodecConfig, EncodedPacket
from channel.dialect import cosim_ncs as mav
from channel.framing import (
    CHUNK_BYTES,
    CONTROLLER_ID,
    HEADER_LEN,
    MAX_STATES,
    SENSOR_ID,
    FrameCodec,
    FrameError,
    frag_count_for,
)

__all__ = ["ALL_KINDS", "CONTROLLER_ID", "SENSOR_ID", "AttackStats", "main", "read_replay_file", "run_attack"]

K_MAX = 2**32 - 1               # uint32 k
U16_MAX = 2**16 - 1
ONE_FRAG_BITS = 8 * CHUNK_BYTES  # largest data_bits that still fits one fragment
MAX_DATAGRAM = 65507            # IPv4 UDP payload limit
_NAN_BITS = (0x7FF0000000000001, 0xFFF8000000000000, 0x7FFFFFFFFFFFFFFF)  # sNaN, -qNaN, qNaN with payload
NONFINITE = (math.nan, math.inf, -math.inf) + tuple(struct.unpack("<d", struct.pack("<Q", b))[0] for b in _NAN_BITS)


@dataclass
class AttackStats:
    sent: dict[str, int]        # datagrams the OS accepted, per kind
    errors: int                 # sends the OS refused

    @property
    def total(self) -> int:
        return sum(self.sent.values()) + self.errors


def _loopback(host: str) -> str:
    return loopback(host, "target", "the attacker")


def parse_target(text: str) -> tuple[str, int]:
    """``"127.0.0.1:14550"`` -> ``("127.0.0.1", 14550)`` (loopback checked by run_attack)."""
    return parse_address(text, min_port=1)


def read_replay_file(path: str | Path) -> list[bytes]:
    """Datagrams from a file of hex lines (blank lines and ``#`` comments skipped)."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            data = bytes.fromhex(line)
        except ValueError:
            raise ValueError(f"{path}:{n}: not a hex datagram") from None
        if not 1 <= len(data) <= MAX_DATAGRAM:
            raise ValueError(f"{path}:{n}: datagram of {len(data)} bytes, expected 1..{MAX_DATAGRAM}")
        out.append(data)
    return out


# ------------------------------------------------------------------------------------------ building

class _Forger:
    """Packs dialect messages as one sender: valid CRC, own seq; signed with a wrong key if ``signed``."""

    def __init__(self, rng: random.Random, ids: tuple[int, int], signed: bool) -> None:
        self._mav = mav.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        self._mav.seq = rng.randrange(256)
        if signed:
            s = self._mav.signing
            s.secret_key, s.link_id, s.sign_outgoing = rng.randbytes(32), rng.randrange(256), True
            # deterministic timestamps: random, or near the 48-bit maximum (a stream lock-out attempt)
            s.timestamp = rng.choice((rng.randrange(1, 2**47), 2**48 - 1 - rng.randrange(2**20, 2**21)))

    def pack(self, msg) -> bytes:
        frame = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return frame

    def control(self, k: int, *, n_coeffs: int, basis: str = "real", index_coding: str = "fixed",
                value_coding: str = "float32", value_bits: int = 32, n_support: int = 0, scale: float = 0.0,
                data_bits: int = 0, frag_index: int = 0, frag_count: int = 1, chunk: bytes = b"") -> bytes:
        """One SPARSE_CONTROL frame with any uint field values (no consistency checks)."""
        msg = self._mav.sparse_control_encode(
            k, n_coeffs, codec.BASES.index(basis), codec.INDEX_CODINGS.index(index_coding),
            codec.VALUE_CODINGS.index(value_coding), value_bits, n_support, scale, data_bits, frag_index,
            frag_count, chunk.ljust(CHUNK_BYTES, b"\0"))
        return self.pack(msg)

    def packet(self, k: int, p: EncodedPacket, frags: Sequence[int] | None = None) -> list[bytes]:
        """The fragments ``frags`` (default all) of packet p, as FrameCodec.control_frames lays them out."""
        count = frag_count_for(p.data_bits)
        return [self.control(k, n_coeffs=p.n_coeffs, basis=p.basis, index_coding=p.index_coding,
                             value_coding=p.value_coding, value_bits=p.value_bits, n_support=p.n_support,
                             scale=p.scale, data_bits=p.data_bits, frag_index=i, frag_count=count,
                             chunk=p.data[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES])
                for i in (range(count) if frags is None else frags)]

    def state(self, k: int, n_states: int, x: Sequence[float]) -> bytes:
        x16 = list(x)[:MAX_STATES] + [0.0] * (MAX_STATES - len(x))
        return self.pack(self._mav.plant_state_encode(k, n_states, x16))


class _Ctx:
    """What one (target, kind) generator draws on: its RNG, the victim's parameters and the k guess."""

    def __init__(self, rng: random.Random, n_coeffs: int, basis: str, n_states: int, signed: bool,
                 k_now: Callable[[], int], replay: tuple[bytes, ...]) -> None:
        self.rng, self.n_coeffs, self.basis, self.n_states = rng, n_coeffs, basis, n_states
        self.signed, self.k_now, self.replay = signed, k_now, replay
        self.attacker = self.forger((rng.randrange(3, 256), rng.randrange(256)))
        # well-formed frames claim to be the genuine sender's, so they reach every check a receiver makes
        self.as_controller, self.as_sensor = self.forger(CONTROLLER_ID), self.forger(SENSOR_ID)

    def forger(self, ids: tuple[int, int], signed: bool | None = None) -> _Forger:
        return _Forger(self.rng, ids, self.signed if signed is None else signed)

    def theta_packet(self, n_coeffs: int | None = None, max_support: int | None = None) -> EncodedPacket:
        """Random sparse theta (Gaussian values) for n_coeffs in our basis, encoded with the real codec."""
        rng, big_n = self.rng, self.n_coeffs if n_coeffs is None else n_coeffs
        n = codec.index_space(big_n, self.basis)
        s = rng.randint(1, max(1, min(n, max_support or max(1, n // 4))))
        idx = rng.sample(range(n), s)
        if self.basis == "real":
            theta = np.zeros(big_n)
            theta[idx] = [rng.gauss(0.0, 1.0) for _ in idx]
        else:                                   # conjugate symmetric, entry m at position m + M
            m = big_n // 2
            theta = np.zeros(big_n, dtype=np.complex128)
            for j in idx:
                v = complex(rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0) if j else 0.0)
                theta[m + j], theta[m - j] = v, v.conjugate()
        return codec.encode(theta, self.basis, CodecConfig())

    def x(self, n: int) -> list[float]:
        return [self.rng.gauss(0.0, 1.0) for _ in range(n)]

    def past_k(self) -> int:
        return max(0, self.k_now() - self.rng.randint(1, 50))


def _ensure_invalid(buf: bytearray) -> bytes:
    """``buf`` unless it happens to parse (astronomically rare): then break its CRC."""
    try:
        FrameCodec().parse(bytes(buf))
    except FrameError:
        return bytes(buf)
    buf[HEADER_LEN + buf[1]] ^= 0xFF
    return bytes(buf)


# ------------------------------------------------------------------------------------------ kinds

def _random(c: _Ctx) -> Iterator[bytes]:
    rng = c.rng
    while True:
        yield _ensure_invalid(bytearray(rng.randbytes(rng.randint(1, 300))))
        # a look-alike: magic, a len that matches the datagram, our msgid -- reaches the CRC check
        iflags, mlen = rng.choice((0, 0, 1)), rng.randint(0, 255)
        buf = bytearray(rng.randbytes(HEADER_LEN + mlen + 2 + 13 * iflags))
        buf[0:3] = bytes((mav.PROTOCOL_MARKER_V2, mlen, iflags))
        msgid = rng.choice((mav.MAVLINK_MSG_ID_SPARSE_CONTROL, mav.MAVLINK_MSG_ID_PLANT_STATE))
        buf[7:10] = msgid.to_bytes(3, "little")
        yield _ensure_invalid(buf)


def _plain_frame(c: _Ctx, plain: _Forger) -> bytes:
    if c.rng.random() < 0.5:
        return plain.packet(c.k_now(), c.theta_packet(), frags=[0])[0]
    return plain.state(c.k_now(), c.n_states, c.x(c.n_states))


def _truncated(c: _Ctx) -> Iterator[bytes]:
    rng = c.rng
    plain = c.forger((rng.randrange(3, 256), rng.randrange(256)), signed=False)
    while True:
        frame = _plain_frame(c, plain)
        yield frame[:rng.randint(1, len(frame) - 1)]                     # -> LENGTH
        buf = bytearray(_plain_frame(c, plain))
        buf[rng.randrange(HEADER_LEN, len(buf))] ^= rng.randint(1, 255)  # payload or CRC byte -> CRC
        yield bytes(buf)


def _control_at(k_of: Callable[[_Ctx], int]) -> Callable[[_Ctx], Iterator[bytes]]:
    def gen(c: _Ctx) -> Iterator[bytes]:
        while True:
            yield from c.as_controller.packet(k_of(c), c.theta_packet())
    return gen


def _control_current(c: _Ctx) -> Iterator[bytes]:
    while True:
        k = max(0, c.k_now() + c.rng.choice((-1, 0, 0, 1)))
        yield c.as_controller.packet(k, c.theta_packet(), frags=[0])[0]


def _control_wrong_n(c: _Ctx) -> Iterator[bytes]:
    rng, big_n = c.rng, c.n_coeffs
    huge = codec.MAX_COEFFS if big_n != codec.MAX_COEFFS else codec.MAX_COEFFS - 2   # odd: fine for complex
    others = [n for n in (big_n + 1, big_n - 1, 2 * big_n + 1, 0) if n != big_n and 0 <= n <= codec.MAX_COEFFS]
    n_huge = codec.index_space(huge, c.basis)
    per_coeff = 64 if c.basis == "complex" else 32          # float32 values per supported coefficient
    for variant in itertools.cycle(("encoded", "bitmap", "enumerative", "other")):
        k = c.k_now() + rng.randint(0, 2)
        if variant == "encoded":                             # a real, decodable packet with N = 65535
            yield c.as_controller.packet(k, c.theta_packet(huge, max_support=20))[0]
        elif variant == "bitmap":                            # claims (nearly) full support, one fragment
            yield c.as_controller.control(k, n_coeffs=huge, basis=c.basis, index_coding="bitmap",
                                     n_support=rng.choice((n_huge, rng.randint(1000, n_huge))),
                                     data_bits=ONE_FRAG_BITS, chunk=rng.randbytes(CHUNK_BYTES))
        elif variant == "enumerative":                       # layout-consistent: the decoder ranks over n
            s = rng.randint(2, 40)
            while s > 1 and codec.index_bits("enumerative", n_huge, s) + s * per_coeff > ONE_FRAG_BITS:
                s -= 1
            bits = codec.index_bits("enumerative", n_huge, s) + s * per_coeff
            data = bytearray(rng.randbytes(-(-bits // 8)))
            if bits % 8:
                data[-1] &= (0xFF << (8 - bits % 8)) & 0xFF  # zero padding, as the codec requires
            yield c.as_controller.control(k, n_coeffs=huge, basis=c.basis, index_coding="enumerative",
                                     n_support=s, data_bits=bits, chunk=bytes(data))
        else:
            n = rng.choice(others)
            if n >= 1 and (c.basis == "real" or n % 2):
                yield c.as_controller.packet(k, c.theta_packet(n, max_support=20))[0]
            else:                                            # N the codec cannot encode: an empty packet
                yield c.as_controller.control(k, n_coeffs=n, basis=c.basis)


def _control_oversized(c: _Ctx) -> Iterator[bytes]:
    rng, count = c.rng, frag_count_for(U16_MAX)             # 35 fragments for data_bits = 65535
    n = codec.index_space(c.n_coeffs, c.basis)
    for variant in itertools.cycle(("max", "max", "frag_count", "frag_index")):
        k = c.k_now() + rng.randint(0, 8)                    # spread over k: fills the pending buffers
        index = rng.randrange(count)
        frag_count = 255 if variant == "frag_count" else count
        if variant == "frag_index":
            index = 255
        size = min(CHUNK_BYTES, -(-U16_MAX // 8) - index * CHUNK_BYTES)   # the last one is shorter
        yield c.as_controller.control(k, n_coeffs=c.n_coeffs, basis=c.basis, index_coding="bitmap", n_support=n,
                                 data_bits=U16_MAX, frag_index=index, frag_count=frag_count,
                                 chunk=rng.randbytes(size if size > 0 else CHUNK_BYTES))


def _state_at(k_of: Callable[[_Ctx], int]) -> Callable[[_Ctx], Iterator[bytes]]:
    def gen(c: _Ctx) -> Iterator[bytes]:
        while True:
            yield c.as_sensor.state(k_of(c), c.n_states, c.x(c.n_states))
    return gen


def _state_wrong_n(c: _Ctx) -> Iterator[bytes]:
    wrong = [n for n in (MAX_STATES, c.n_states + 1, c.n_states - 1) if n != c.n_states and n >= 0]
    while True:
        n = c.rng.choice(wrong)
        yield c.as_sensor.state(c.k_now() + c.rng.randint(0, 2), n, c.x(min(n, MAX_STATES)))


def _state_nonfinite(c: _Ctx) -> Iterator[bytes]:
    while True:
        x = c.x(c.n_states)
        for j in c.rng.sample(range(c.n_states), c.rng.randint(1, c.n_states)):
            x[j] = c.rng.choice(NONFINITE)
        yield c.as_sensor.state(c.k_now() + c.rng.randint(0, 2), c.n_states, x)


def _spoofed_ids(c: _Ctx) -> Iterator[bytes]:
    """Plausible traffic in both directions from another sender's ids (the receiver's peer check)."""
    controller, sensor = c.forger((CONTROLLER_ID[0] + 2, 1)), c.forger((SENSOR_ID[0] + 2, 1))
    while True:
        yield from controller.packet(c.k_now() + c.rng.randint(0, 2), c.theta_packet())
        yield sensor.state(c.k_now() + c.rng.randint(0, 2), c.n_states, c.x(c.n_states))


def _replay(c: _Ctx) -> Iterator[bytes]:
    yield from itertools.cycle(c.replay)


KINDS: dict[str, Callable[[_Ctx], Iterator[bytes]]] = {
    "random": _random,
    "truncated": _truncated,
    "control_future": _control_at(lambda c: c.k_now() + c.rng.randint(1, 5)),
    "control_past": _control_at(_Ctx.past_k),
    "control_huge_k": _control_at(lambda c: K_MAX),
    "control_current": _control_current,
    "control_wrong_n": _control_wrong_n,
    "control_oversized": _control_oversized,
    "state_future": _state_at(lambda c: c.k_now() + c.rng.randint(1, 5)),
    "state_past": _state_at(_Ctx.past_k),
    "state_huge_k": _state_at(lambda c: K_MAX),
    "state_wrong_n": _state_wrong_n,
    "state_nonfinite": _state_nonfinite,
    "spoofed_ids": _spoofed_ids,
    "replay": _replay,
}
ALL_KINDS: tuple[str, ...] = tuple(KINDS)


# ------------------------------------------------------------------------------------------ running

def _check(targets, n_coeffs, basis, n_states, count, duration_s, rate_hz, period_wall_s, kinds):
    if not targets:
        raise ValueError("no target: give at least one 127.0.0.1:PORT")
    out = []
    for host, port in targets:
        if not (isinstance(port, int) and 1 <= port <= 65535):
            raise ValueError(f"target port {port!r}: expected 1..65535")
        out.append((_loopback(host), port))
    if basis not in codec.BASES:
        raise ValueError(f"basis={basis!r}: expected one of {codec.BASES}")
    if not (isinstance(n_coeffs, int) and 1 <= n_coeffs <= codec.MAX_COEFFS) or (basis == "complex" and n_coeffs % 2 == 0):
        raise ValueError(f"n_coeffs={n_coeffs!r}: expected 1..{codec.MAX_COEFFS} (odd for basis complex)")
    if not (isinstance(n_states, int) and 1 <= n_states <= MAX_STATES):
        raise ValueError(f"n_states={n_states!r}: expected 1..{MAX_STATES}")
    if not (isinstance(count, int) and count >= 0):
        raise ValueError(f"count={count!r}: expected an int >= 0")
    for name, v, lo_ok in (("duration_s", duration_s, False), ("rate_hz", rate_hz, True),
                           ("period_wall_s", period_wall_s, False)):
        if not (math.isfinite(v) and (v >= 0 if lo_ok else v > 0)):
            raise ValueError(f"{name}={v!r}: expected a finite value {'>= 0' if lo_ok else '> 0'}")
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown kinds {unknown}: expected some of {', '.join(ALL_KINDS)}")
    return out


def run_attack(targets: list[tuple[str, int]], *, n_coeffs: int, basis: str, n_states: int, count: int,
               duration_s: float, rate_hz: float, seed: int, kinds: tuple[str, ...] = ALL_KINDS,
               signed_forgeries: bool = False, period_wall_s: float = 0.1, stop: threading.Event | None = None,
               replay: Sequence[bytes] = (), k0: int = 0) -> AttackStats:
    """Send at most ``count`` datagrams within ``duration_s`` (see the module docstring); never raises on sends.

    ``replay``: datagrams for the replay kind (skipped when empty). ``k0``: the k guess at the start.
    Datagram i goes to target i mod len(targets); each target cycles through the kinds in order.
    """
    targets = _check(targets, n_coeffs, basis, n_states, count, duration_s, rate_hz, period_wall_s, kinds)
    replay = tuple(bytes(d) for d in replay)
    active = [k for k in dict.fromkeys(kinds) if k != "replay" or replay]
    if not active:
        raise ValueError("nothing to send: the only kind is replay and no replay datagrams were given")
    stop = stop or threading.Event()
    t0 = time.monotonic()

    def k_now() -> int:
        return min(K_MAX, max(0, k0 + math.floor((time.monotonic() - t0) / period_wall_s)))

    gens = [[KINDS[kind](_Ctx(random.Random(f"cosim-attack:{seed}:{ti}:{kind}"), n_coeffs, basis, n_states,
                              signed_forgeries, k_now, replay)) for kind in active]
            for ti in range(len(targets))]
    socks = []
    stats = AttackStats(sent=dict.fromkeys(active, 0), errors=0)
    try:
        for t in targets:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.connect(t)                    # connected: the OS reports ECONNREFUSED from ICMP
        deadline, turn = t0 + duration_s, [0] * len(targets)
        for i in range(count):
            if stop.is_set() or time.monotonic() >= deadline:
                break
            if rate_hz:                     # fixed schedule t0 + i/rate: no drift
                due = t0 + i / rate_hz
                if due > time.monotonic() and stop.wait(min(due, deadline) - time.monotonic()):
                    break
                if time.monotonic() >= deadline:
                    break
            ti = i % len(targets)
            j, turn[ti] = turn[ti], (turn[ti] + 1) % len(active)
            data = next(gens[ti][j])
            try:
                socks[ti].send(data)
                stats.sent[active[j]] += 1
            except OSError:
                stats.errors += 1
    finally:
        for s in socks:
            s.close()
    return stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m channel.attack", description=__doc__.split("\n")[0])
    p.add_argument("--target", action="append", required=True, metavar="HOST:PORT",
                   help="loopback node to attack (repeatable)")
    p.add_argument("--n-coeffs", type=int, default=101, help="N of the victim's theta (default 101)")
    p.add_argument("--basis", choices=codec.BASES, default="complex", help="victim's basis (default complex)")
    p.add_argument("--n-states", type=int, default=2, help="victim plant's state dimension (default 2)")
    p.add_argument("--count", type=int, default=1000, help="datagrams at most (default 1000)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds at most (default 10)")
    p.add_argument("--rate", type=float, default=100.0, help="datagrams per second, 0 = unpaced (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kinds", default="all", help=f"comma-separated subset of: {','.join(ALL_KINDS)}")
    p.add_argument("--signed-forgeries", action="store_true", help="sign well-formed frames with a wrong key")
    p.add_argument("--period-wall", type=float, default=0.1, help="victim's wall-clock period, s (k guess)")
    p.add_argument("--k0", type=int, default=0, help="k guess at the start (default 0)")
    p.add_argument("--replay-from", default=None, metavar="FILE", help="hex datagrams, one a line")
    a = p.parse_args(argv)
    stop = threading.Event()
    try:
        kinds = ALL_KINDS if a.kinds == "all" else tuple(k.strip() for k in a.kinds.split(",") if k.strip())
        replay = read_replay_file(a.replay_from) if a.replay_from else ()
        targets = [parse_target(t) for t in a.target]
        kw = dict(n_coeffs=a.n_coeffs, basis=a.basis, n_states=a.n_states, count=a.count,
                  duration_s=a.duration, rate_hz=a.rate, seed=a.seed, kinds=kinds,
                  signed_forgeries=a.signed_forgeries, period_wall_s=a.period_wall, stop=stop, replay=replay,
                  k0=a.k0)
    except (ValueError, OSError) as exc:
        print(f"attack: error: {exc}", file=sys.stderr)
        return 2
    result: list[AttackStats | BaseException] = []

    def work() -> None:
        try:
            result.append(run_attack(targets, **kw))
        except BaseException as exc:        # reported below, in the main thread
            result.append(exc)

    th = threading.Thread(target=work, name="attack", daemon=True)
    th.start()
    try:
        while th.is_alive():
            th.join(0.1)                    # interruptible by Ctrl-C
    except KeyboardInterrupt:
        stop.set()
        th.join()
    if isinstance(result[0], BaseException):
        print(f"attack: error: {result[0]}", file=sys.stderr)
        return 2
    print(json.dumps(asdict(result[0]), separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
