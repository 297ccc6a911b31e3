"""Decoder fuzz: random bytes, bit flips, truncations, insertions and CRC-fixed payload mutations of valid
frames (one-period packets, plans of packetized predictive control, states) go through parse -> Reassembler -> decode (only FrameError/CodecError may come out) and through
the receive path ``channel.receive.Receiver`` (which never raises: every datagram is an outcome).

CRC-fixed mutations (payload corrupted, CRC recomputed) get past the frame check, so they exercise the
codec's untrusted-input decoder rather than just the CRC. The default suite runs 2 000 cases; the slow
one 100 000.
"""
from __future__ import annotations

import random

import numpy as np
import pytest

from channel.codec import CodecConfig, CodecError, EncodedPacket, decode, encode
from channel.dialect import cosim_ncs as mav
from channel.framing import FrameCodec, FrameError
from channel.receive import OUTCOMES, Expected, Receiver, Reassembler

KEY = bytes(range(32))


def corpus() -> list[bytes]:
    """Valid frames: every coding, both bases, a fragmented packet, a state."""
    rng = np.random.default_rng(0)
    tx = FrameCodec()
    frames = []
    real = np.zeros(101)
    real[rng.choice(101, 8, replace=False)] = rng.normal(size=8)
    cplx = np.zeros(101, dtype=complex)
    for j in (0, 3, 17, 50):
        c = complex(rng.normal(), 0.0 if j == 0 else rng.normal())
        cplx[50 + j], cplx[50 - j] = c, c.conjugate()
    for index_coding in ("fixed", "bitmap", "enumerative"):
        for value_coding, b in (("float32", 32), ("float16", 16), ("uniform", 3), ("uniform", 12)):
            cfg = CodecConfig(index_coding, value_coding, b if value_coding == "uniform" else 12)
            frames += tx.control_frames(1, encode(real, "real", cfg))
            frames += tx.control_frames(2, encode(cplx, "complex", cfg))
    frames += tx.control_frames(3, encode(rng.normal(size=255), "real", CodecConfig("bitmap", "float32")))
    frames.append(tx.state_frame(4, rng.normal(size=6)))
    frames.append(tx.state_frame(4, rng.normal(size=6), plan_first=2))
    for cfg in (CodecConfig(), CodecConfig("enumerative", "uniform", 5)):   # plans of 3 periods (SPARSE_PLAN)
        frames += tx.control_frames(2, encode(np.array([cplx, 0.5 * cplx, cplx]), "complex", cfg))
        frames += tx.control_frames(1, encode(np.array([real, -real, real]), "real", cfg))
    return frames


def recrc(frame: bytearray) -> bytes:
    """Recompute the CRC so that a payload mutation reaches the field and codec checks."""
    msgid = int.from_bytes(frame[7:10], "little")
    cls = mav.mavlink_map.get(msgid)
    end = 10 + frame[1]
    if cls is None or len(frame) < end + 2:
        return bytes(frame)
    crc = mav.x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([cls.crc_extra]))
    frame[end:end + 2] = crc.crc.to_bytes(2, "little")
    return bytes(frame)


def mutate(rnd: random.Random, frames: list[bytes]) -> bytes:
    f = bytearray(rnd.choice(frames))
    kind = rnd.randrange(6)
    if kind == 0:
        return rnd.randbytes(rnd.randrange(300))
    if kind == 1:                                      # bit flips
        for _ in range(rnd.randint(1, 4)):
            f[rnd.randrange(len(f))] ^= 1 << rnd.randrange(8)
        return bytes(f)
    if kind == 2:                                      # truncation
        return bytes(f[:rnd.randrange(len(f))])
    if kind == 3:                                      # insertion
        i = rnd.randrange(len(f) + 1)
        return bytes(f[:i] + rnd.randbytes(rnd.randint(1, 8)) + f[i:])
    # kinds 4, 5: payload bytes changed (header fields, data), CRC fixed up; 5 also changes the length
    if kind == 5:
        f[1] = rnd.randrange(256)
        f = f[:10 + f[1]].ljust(10 + f[1], b"\0") + b"\0\0"
    for _ in range(rnd.randint(1, 3)):
        if f[1]:
            f[10 + rnd.randrange(f[1])] = rnd.randrange(256)
    return recrc(f)


def run_pipeline(rx: FrameCodec, ra: Reassembler, datagram: bytes) -> None:
    try:
        frame = rx.parse(datagram)
        if frame.message in ("SPARSE_CONTROL", "SPARSE_PLAN"):
            if ra.k != frame.k:
                ra.reset(frame.k)
            for pkt, _ in ra.add(frame)[1]:
                out = decode(pkt)
                assert np.all(np.isfinite(out))
    except (FrameError, CodecError):
        pass


def receivers() -> list[Receiver]:
    """Receive paths expecting each shape of the corpus (so mutations reach reassembly and decode)."""
    out = []
    for basis in ("real", "complex"):
        for index_coding in ("auto", "bitmap"):
            for value_coding, b in (("float32", 12), ("uniform", 12), ("uniform", 3)):
                out.append(Receiver(Expected("SPARSE_CONTROL", (1, 1), 101, basis,
                                             CodecConfig(index_coding, value_coding, b))))
    out.append(Receiver(Expected("SPARSE_CONTROL", (1, 1), 255, "real", CodecConfig("bitmap"))))
    for basis in ("real", "complex"):
        for cfg in (CodecConfig(), CodecConfig("enumerative", "uniform", 5)):
            out.append(Receiver(Expected("SPARSE_CONTROL", (1, 1), 101, basis, cfg, horizon=3)))
    out.append(Receiver(Expected("PLANT_STATE", (1, 1), n_states=6)))
    return out


def feed_all(rnd: random.Random, rxs: list[Receiver], datagram: bytes) -> None:
    for r in rxs:
        if r.expected.message == "PLANT_STATE":
            r.window(0, 5)
        elif rnd.random() < 0.3 or not r.open:
            r.close()
            r.begin(rnd.choice((1, 2, 3)))
        assert r.feed(datagram).kind in OUTCOMES
        assert_accounts(r)


def assert_accounts(r: Receiver) -> None:
    """The receive path's invariant, after every datagram: each datagram is one outcome (a packet that fails
    to decode at close moves its fragments from accepted to rejected, keeping the sum), the reasons add up to
    their buckets, and no count is negative."""
    r._fed = getattr(r, "_fed", 0) + 1
    c = r.counts
    assert sum(c.values()) == r._fed and min(c.values()) >= 0, (c, r._fed)
    assert sum(r.rejected_by.values()) == c["rejected"] and sum(r.foreign_by.values()) == c["foreign"]


def fuzz(n_cases: int, seed: int) -> None:
    rnd = random.Random(seed)
    frames = corpus()
    signed = [FrameCodec(signing_key=KEY, timestamp=1).state_frame(0, [1.0])]
    rx, ra, rx_signed = FrameCodec(), Reassembler(), FrameCodec(signing_key=KEY, clock=lambda: 1)
    rxs = receivers()
    for _ in range(n_cases):
        datagram = mutate(rnd, frames)
        run_pipeline(rx, ra, datagram)
        feed_all(rnd, rxs, datagram)
        run_pipeline(rx_signed, ra, mutate(rnd, signed))


def fuzz_packets(n_cases: int, seed: int) -> None:
    """decode() on EncodedPackets with random (mostly plausible) header fields and random data."""
    rnd = random.Random(seed)
    for _ in range(n_cases):
        n_bits = rnd.randrange(400)
        pkt = EncodedPacket(
            n_coeffs=rnd.choice([1, 2, 3, 101, 255, rnd.randrange(70000)]),
            basis=rnd.choice(["real", "complex", "x"]),
            index_coding=rnd.choice(["fixed", "bitmap", "enumerative", "auto"]),
            value_coding=rnd.choice(["float32", "float16", "uniform"]),
            value_bits=rnd.choice([2, 3, 12, 16, 24, 32, rnd.randrange(256)]),
            scale=rnd.choice([0.0, 1.0, 3.5, float("inf"), -1.0]),
            n_support=rnd.choice([0, 1, 2, 8, rnd.randrange(300)]),
            data=rnd.randbytes(-(-n_bits // 8)), data_bits=n_bits,
            horizon=rnd.choice([1, 1, 2, 3, 32, 0, 255, 300, -1]))
        try:
            decode(pkt)
        except CodecError:
            pass


def test_fuzz_small():
    fuzz(1000, seed=1)
    fuzz_packets(1000, seed=2)


@pytest.mark.slow
def test_fuzz_large():
    fuzz(50_000, seed=11)
    fuzz_packets(50_000, seed=12)


def test_corrupt_datagram_does_not_swallow_the_next_good_one():
    frames = corpus()
    rnd = random.Random(3)
    rx = FrameCodec()
    for good in frames[:20]:
        for bad in (good[:len(good) // 2], good[:-1], b"\xfd", b"\xfd\xff" + bytes(5)):
            with pytest.raises(FrameError):
                rx.parse(bad)
            assert rx.parse(good).message in ("SPARSE_CONTROL", "PLANT_STATE")
        with pytest.raises((FrameError, CodecError)):
            rx.parse(b"\xfd" + rnd.randbytes(40))
        assert rx.parse(good) is not None
