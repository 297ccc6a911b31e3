"""Our struct framing against pymavlink: the same bytes for every message we send, and pymavlink accepts them.

channel/wire.py and FrameCodec build frames without pymavlink's message objects; here pymavlink's generated
code (``MAVLink_*_message.pack`` with the MAVLink state object: seq, ids, signing) is the reference for the
bytes, signed and unsigned, and its parser (``MAVLink.parse_char`` / ``parse_buffer``, signature checked)
reads every frame back to the same fields. The X.25 CRC is checked against pymavlink's pure-Python
``_x25crc_slow`` (the spec's algorithm, whatever CRC backend pymavlink picked).
"""
from __future__ import annotations

import random
import struct

import numpy as np
import pytest

from channel import codec, framing, wire
from channel.codec import CodecConfig, EncodedPacket, encode
from channel.dialect import cosim_ncs as mav
from channel.framing import CHUNK_BYTES, FrameCodec

KEY = bytes(range(32))


def reference_crc(data: bytes, crc_extra: int) -> int:
    crc = mav._x25crc_slow(data)
    crc.accumulate(bytes([crc_extra]))
    return crc.crc


def test_crc_is_pymavlinks_x25_with_crc_extra():
    rnd = random.Random(0)
    cases = [(b"", e) for e in range(256)] + [(bytes(range(256)), 0), (b"\xff" * 300, 255)]
    cases += [(rnd.randbytes(rnd.randrange(300)), rnd.randrange(256)) for _ in range(3000)]
    for data, extra in cases:
        assert wire.crc16_int(data, extra) == reference_crc(data, extra)
        assert wire.crc16(data, extra) == struct.pack("<H", reference_crc(data, extra))
    # the standard check value of CRC-16/MCRF4XX ("123456789" -> 0x6F91), before the CRC_EXTRA byte
    c = mav._x25crc_slow(b"123456789")
    assert c.crc == 0x6F91


def test_truncation_keeps_one_byte():
    assert wire.truncate(b"\0\0\0") == b"\0"
    assert wire.truncate(b"\1\0\2\0\0") == b"\1\0\2"
    assert wire.truncate(b"") == b""


def pymavlink_state(sysid: int, compid: int, seq: int, signing: tuple[bytes, int, int] | None):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.seq = seq
    if signing:
        m.signing.secret_key, m.signing.link_id, m.signing.timestamp = signing
        m.signing.sign_outgoing = True
    return m


def reference_control_frames(p: EncodedPacket, k: int, sysid: int, compid: int, seq: int,
                             signing: tuple[bytes, int, int] | None) -> list[bytes]:
    """What pymavlink builds for the fragments of ``p`` (one state object, seq and timestamp advancing)."""
    m = pymavlink_state(sysid, compid, seq, signing)
    count = framing.frag_count_for(p.data_bits)
    out = []
    for i in range(count):
        chunk = p.data[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES].ljust(CHUNK_BYTES, b"\0")
        msg = m.sparse_control_encode(k, p.n_coeffs, codec.BASES.index(p.basis),
                                      codec.INDEX_CODINGS.index(p.index_coding),
                                      codec.VALUE_CODINGS.index(p.value_coding), p.value_bits, p.n_support,
                                      p.scale, p.data_bits, i, count, chunk)
        out.append(bytes(msg.pack(m)))
        m.seq = (m.seq + 1) % 256
    return out


def random_packets(rnd: random.Random) -> list[EncodedPacket]:
    """Encoded packets of every coding, both bases, empty, dense and multi-fragment ones."""
    out = []
    for _ in range(40):
        basis = rnd.choice(("real", "complex"))
        n = rnd.choice((1, 3, 51, 101, 255, 1001))
        theta = np.zeros(n, dtype=float if basis == "real" else complex)
        m = n // 2
        for _ in range(rnd.choice((0, 1, 4, n))):
            j = rnd.randrange(n if basis == "real" else m + 1)
            if basis == "real":
                theta[j] = rnd.uniform(-100, 100)
            else:
                c = complex(rnd.uniform(-9, 9), 0.0 if j == 0 else rnd.uniform(-9, 9))
                theta[m + j], theta[m - j] = c, c.conjugate()
        vc, b = rnd.choice((("float32", 12), ("float16", 12), ("uniform", rnd.randint(2, 24))))
        cfg = CodecConfig(rnd.choice(("auto", "fixed", "bitmap", "enumerative")), vc, b)
        out.append(encode(theta, basis, cfg))
    return out


def test_control_frames_are_the_bytes_pymavlink_builds():
    rnd = random.Random(1)
    packets = random_packets(rnd)
    assert any(framing.frag_count_for(p.data_bits) > 1 for p in packets)
    for p in packets:
        for signed in (False, True):
            sysid, compid, link_id, seq = rnd.randrange(256), rnd.randrange(256), rnd.randrange(256), rnd.randrange(256)
            ts = rnd.choice((0, 1, rnd.randrange(2**48), 2**48 - 1, 2**48 + 5))   # pymavlink keeps 6 bytes
            k = rnd.choice((0, 50, 2**32 - 1))
            fc = FrameCodec(sysid, compid, signing_key=KEY if signed else None, link_id=link_id, timestamp=ts)
            fc._mav.seq = seq
            ours = fc.control_frames(k, p)
            assert ours == reference_control_frames(p, k, sysid, compid, seq, (KEY, link_id, ts) if signed else None)
            assert fc._mav.seq == (seq + len(ours)) % 256


def test_state_frames_are_the_bytes_pymavlink_builds():
    rnd = random.Random(2)
    for _ in range(300):
        signed = rnd.random() < 0.5
        sysid, compid, link_id, seq = rnd.randrange(256), rnd.randrange(256), rnd.randrange(256), rnd.randrange(256)
        ts = rnd.randrange(2**48)
        x = [rnd.choice((0.0, -0.0, 1e-310, -1e300, rnd.gauss(0, 1e3))) for _ in range(rnd.randrange(17))]
        k = rnd.randrange(2**32)
        fc = FrameCodec(sysid, compid, signing_key=KEY if signed else None, link_id=link_id, timestamp=ts)
        fc._mav.seq = seq
        m = pymavlink_state(sysid, compid, seq, (KEY, link_id, ts) if signed else None)
        padded = x + [0.0] * (16 - len(x))
        assert fc.state_frame(k, np.array(x)) == bytes(m.plant_state_encode(k, len(x), padded).pack(m))


def test_pymavlink_parses_every_frame_we_build_and_checks_the_signature():
    rnd = random.Random(3)
    packets = random_packets(rnd)
    for signed in (False, True):
        tx = FrameCodec(3, 4, signing_key=KEY if signed else None, link_id=7, timestamp=10**12)
        frames, sent = [], []
        for p in packets:
            for i, f in enumerate(tx.control_frames(9, p)):
                frames.append(f)
                sent.append(("SPARSE_CONTROL", p, i))
        for j in range(20):
            x = [rnd.gauss(0, 1) for _ in range(rnd.randrange(17))]
            frames.append(tx.state_frame(j, x))
            sent.append(("PLANT_STATE", x, j))
        def parser():
            rx = mav.MAVLink(None)
            if signed:
                rx.signing.secret_key = KEY            # pymavlink then rejects a frame whose signature is wrong
            return rx
        rx, got = parser(), []
        for f in frames:                               # one frame per datagram, as our receivers read them
            msg = rx.parse_char(f)
            assert msg is not None and msg.get_type() != "BAD_DATA" and msg._signed == signed
            got.append(msg)
        stream = parser().parse_buffer(b"".join(frames))   # a fresh parser: pymavlink refuses replayed timestamps
        assert [m.get_type() for m in stream] == [m.get_type() for m in got]
        for msg, (kind, what, i) in zip(got, sent):
            assert msg.get_type() == kind and (msg.get_srcSystem(), msg.get_srcComponent()) == (3, 4)
            if kind == "SPARSE_CONTROL":
                p = what
                assert (msg.k, msg.n_coeffs, msg.n_support, msg.value_bits, msg.data_bits, msg.frag_index) == (
                    9, p.n_coeffs, p.n_support, p.value_bits, p.data_bits, i)
                assert msg.scale == p.scale and codec.BASES[msg.basis] == p.basis
                assert bytes(msg.data) == p.data[i * CHUNK_BYTES:(i + 1) * CHUNK_BYTES].ljust(CHUNK_BYTES, b"\0")
            else:
                assert (msg.k, msg.n_states) == (i, len(what))
                assert list(msg.x[:len(what)]) == what and not any(msg.x[len(what):])


def test_parse_reads_pymavlink_frames_as_pymavlink_does():
    """pymavlink's bytes (incl. payloads truncated inside the fixed fields) parse to pymavlink's own fields."""
    rnd = random.Random(4)
    for _ in range(500):
        m = pymavlink_state(1, 1, rnd.randrange(256), None)
        data_bits = rnd.choice((0, 1, 8, 59, 1880))
        count = framing.frag_count_for(data_bits)
        index = rnd.randrange(count)
        size = min(CHUNK_BYTES, -(-data_bits // 8) - index * CHUNK_BYTES)
        chunk = bytes(rnd.choice((0, rnd.randrange(256))) for _ in range(size)).ljust(CHUNK_BYTES, b"\0")
        fields = (rnd.choice((0, 7)), rnd.choice((0, 1, 101)), rnd.randrange(2), rnd.randrange(3), rnd.randrange(3),
                  rnd.choice((0, 12)), rnd.choice((0, 2)), rnd.choice((0.0, 16.5)), data_bits, index, count, chunk)
        frame = bytes(m.sparse_control_encode(*fields).pack(m))
        ref = mav.MAVLink(None).parse_char(frame)
        frag = FrameCodec().parse(frame).fragment
        assert (ref.n_coeffs, ref.n_support, ref.value_bits, ref.scale, ref.data_bits, ref.frag_index,
                ref.frag_count) == (frag.n_coeffs, frag.n_support, frag.value_bits, frag.scale, frag.data_bits,
                                    frag.frag_index, frag.frag_count)
        assert (codec.BASES[ref.basis], codec.INDEX_CODINGS[ref.index_coding],
                codec.VALUE_CODINGS[ref.value_coding]) == (frag.basis, frag.index_coding, frag.value_coding)
        assert bytes(ref.data[:size]) == frag.chunk and len(frag.chunk) == size


def test_layouts_are_checked_against_the_dialect():
    class Changed:
        msgname, id, crc_extra = "SPARSE_CONTROL", 42100, 173
        unpacker = struct.Struct("<IfHHHBBBBBBB235B")
    with pytest.raises(ImportError, match="SPARSE_CONTROL"):
        framing._layout(Changed, "<IfHHHBBBBBB235s")
    assert framing._CONTROL_ID == mav.MAVLINK_MSG_ID_SPARSE_CONTROL and framing._STATE_ID == mav.MAVLINK_MSG_ID_PLANT_STATE
    assert (framing._CONTROL_CRC_EXTRA, framing._STATE_CRC_EXTRA) == (mav.MAVLink_sparse_control_message.crc_extra,
                                                                      mav.MAVLink_plant_state_message.crc_extra)
    assert framing._DATA_AT == wire.HEADER_LEN + 20


def test_plan_frames_and_reporting_state_frames_are_the_bytes_pymavlink_builds():
    """SPARSE_PLAN fragments (packetized predictive control) and PLANT_STATE with its plan_first extension:
    pymavlink's generated code builds the same bytes, signed and unsigned, and its parser reads them back."""
    from channel.framing import PLAN_CHUNK_BYTES
    rnd = random.Random(5)
    for _ in range(40):
        H, basis = rnd.randint(2, 8), rnd.choice(("real", "complex"))
        n = rnd.choice((3, 51, 101))
        plan = np.zeros((H, n), dtype=float if basis == "real" else complex)
        for h in range(H):
            for _ in range(rnd.choice((0, 2, n // 2))):
                j = rnd.randrange(n if basis == "real" else n // 2 + 1)
                if basis == "real":
                    plan[h, j] = rnd.uniform(-50, 50)
                else:
                    c = complex(rnd.uniform(-9, 9), 0.0 if j == 0 else rnd.uniform(-9, 9))
                    plan[h, n // 2 + j], plan[h, n // 2 - j] = c, c.conjugate()
        p = encode(plan, basis, CodecConfig(rnd.choice(("auto", "bitmap")), rnd.choice(("float32", "uniform"))))
        assert p.horizon == H
        signed = rnd.random() < 0.5
        seq, ts, k = rnd.randrange(256), rnd.randrange(2**40), rnd.randrange(2**31)
        fc = FrameCodec(1, 1, signing_key=KEY if signed else None, timestamp=ts)
        fc._mav.seq = seq
        ours = fc.control_frames(k, p)
        m = pymavlink_state(1, 1, seq, (KEY, 0, ts) if signed else None)
        count = framing.frag_count_for(p.data_bits, PLAN_CHUNK_BYTES)
        ref = []
        for i in range(count):
            chunk = p.data[i * PLAN_CHUNK_BYTES:(i + 1) * PLAN_CHUNK_BYTES].ljust(PLAN_CHUNK_BYTES, b"\0")
            ref.append(bytes(m.sparse_plan_encode(k, p.n_coeffs, codec.BASES.index(p.basis),
                                                  codec.INDEX_CODINGS.index(p.index_coding),
                                                  codec.VALUE_CODINGS.index(p.value_coding), p.value_bits,
                                                  p.n_support, p.scale, p.data_bits, i, count, H, chunk).pack(m)))
            m.seq = (m.seq + 1) % 256
        assert ours == ref
        rx = mav.MAVLink(None)
        if signed:
            rx.signing.secret_key = KEY
        for f in ours:
            msg = rx.parse_char(f)
            assert msg.get_type() == "SPARSE_PLAN" and msg.horizon == H and msg.k == k
        x, first = [rnd.gauss(0, 1) for _ in range(rnd.randrange(1, 17))], rnd.randrange(2**31)
        m = pymavlink_state(2, 1, 0, None)
        padded = x + [0.0] * (16 - len(x))
        state = FrameCodec(2, 1).state_frame(k, np.array(x), plan_first=first)
        assert state == bytes(m.plant_state_encode(k, len(x), padded, first + 1).pack(m))
        assert mav.MAVLink(None).parse_char(state).plan_first == first + 1
