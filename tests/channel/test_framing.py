"""MAVLink 2 framing: golden frames, dialect regeneration, fragments, signing, mavutil interop.

Golden frames are checked both ways (build == golden, parse(golden) == object). After an intended
change of the wire format, rewrite them with ``python -m tests.test_framing``.
"""
from __future__ import annotations

import dataclasses
import glob
import os
import re
import socket
from pathlib import Path

import numpy as np
import pytest

from channel import codec
from channel.codec import CodecConfig, decode, encode
from channel.dialect import cosim_ncs as mav
from channel.framing import (CHUNK_BYTES, MAX_SEEN, FrameCodec, FrameError, FrameErrorReason, ParsedFrame,
                             ReplayWindow, install_mavutil_dialect)
from channel.receive import Reassembler

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden"
KEY = bytes(range(32))
TIMESTAMP = 0x0123456789AB
R = FrameErrorReason


def at(ts=TIMESTAMP):
    """A receiver clock standing at signing time ``ts`` (the golden frames' time)."""
    return lambda: ts


def reassemble(ra: Reassembler, frame: ParsedFrame):
    """The single packet a fragment completes (None if it completes none)."""
    if ra.k != frame.k:
        ra.reset(frame.k)
    _, out = ra.add(frame)
    assert len(out) <= 1
    return out[0][0] if out else None


def golden_theta() -> np.ndarray:
    theta = np.zeros(101)
    theta[[2, 9, 17, 30, 51, 64, 80, 99]] = [0.75, -1.25, 2.5, -0.125, 1.0, 3.0, -2.0, 0.5]
    return theta


def golden_frames() -> dict[str, list[bytes]]:
    """Frames of the golden vector: uniform b=12 and float32, unsigned and signed; a PLANT_STATE."""
    theta = golden_theta()
    out = {}
    for signed in (False, True):
        tag = "signed" if signed else "unsigned"
        fc = FrameCodec(7, 9, signing_key=KEY if signed else None, link_id=3, timestamp=TIMESTAMP)
        out[f"control_uniform12_{tag}"] = fc.control_frames(42, encode(theta, "real", CodecConfig("auto", "uniform", 12)))
        out[f"control_float32_{tag}"] = fc.control_frames(43, encode(theta, "real", CodecConfig("auto", "float32")))
        out[f"state_{tag}"] = [fc.state_frame(42, [1.0 / 3.0, -2.0e-7, 12345.678901234567])]
    return out


def read_golden(name: str) -> list[bytes]:
    return [bytes.fromhex(line) for line in (GOLDEN / f"{name}.hex").read_text().split()]


@pytest.mark.parametrize("name", sorted(golden_frames()))
def test_build_matches_golden(name):
    assert golden_frames()[name] == read_golden(name)


def test_parse_golden_gives_the_objects():
    theta = golden_theta()
    for tag, key in (("unsigned", None), ("signed", KEY)):
        rx = FrameCodec(signing_key=key, clock=at())
        for name, cfg, k in (("uniform12", CodecConfig("auto", "uniform", 12), 42), ("float32", CodecConfig(), 43)):
            (frame,) = read_golden(f"control_{name}_{tag}")
            parsed = rx.parse(frame)
            assert (parsed.message, parsed.k, parsed.system_id, parsed.component_id) == ("SPARSE_CONTROL", k, 7, 9)
            assert (parsed.signed, parsed.link_id) == ((True, 3) if key else (False, None))
            pkt = reassemble(Reassembler(), parsed)
            assert pkt == encode(theta, "real", cfg)
            tol = 0.0 if name == "float32" else pkt.scale / (2 * 2047) * (1 + 1e-12)   # float32: dyadic, exact
            assert np.max(np.abs(decode(pkt) - theta)) <= tol
        parsed = rx.parse(read_golden(f"state_{tag}")[0])
        assert parsed == ParsedFrame("PLANT_STATE", 42, 7, 9, 2, key is not None, 3 if key else None,
                                     TIMESTAMP + 2 if key else None, x=(1.0 / 3.0, -2.0e-7, 12345.678901234567))


def test_golden_frames_parse_with_pymavlink_itself():
    """Independent check: pymavlink's own parser (and its signature check) accepts our frames."""
    for tag in ("unsigned", "signed"):
        m = mav.MAVLink(None)
        if tag == "signed":
            m.signing.secret_key = KEY
        for name in ("control_uniform12", "control_float32", "state"):
            (frame,) = read_golden(f"{name}_{tag}")
            msg = m.parse_char(frame)
            assert msg is not None and msg.get_type() in ("SPARSE_CONTROL", "PLANT_STATE")
            assert msg._signed == (tag == "signed")


def test_regenerating_the_dialect_reproduces_the_committed_module(tmp_path):
    from channel.dialect.tools import generate
    out = generate("python", tmp_path / "cosim_ncs.py")
    assert out.read_bytes() == (ROOT / "channel" / "dialect" / "cosim_ncs.py").read_bytes()


def test_dialect_ids_enums_and_sizes():
    xml = (ROOT / "channel" / "dialect" / "cosim_ncs.xml").read_text()
    assert "<include>minimal.xml</include>" in xml
    for name in ("SPARSE_CONTROL", "SPARSE_PLAN"):      # an extension after the data array would stop its truncation
        body = xml.split(f'name="{name}">', 1)[1].split("</message>", 1)[0]
        assert "<extensions" not in body, name
    ours = {mav.MAVLINK_MSG_ID_SPARSE_CONTROL, mav.MAVLINK_MSG_ID_SPARSE_PLAN, mav.MAVLINK_MSG_ID_PLANT_STATE}
    import pymavlink
    for path in glob.glob(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20", "*.xml")):
        ids = {int(i) for i in re.findall(r'<message id="(\d+)"', Path(path).read_text())}
        assert not ids & ours, path
    assert [mav.COSIM_BASIS_REAL, mav.COSIM_BASIS_COMPLEX] == [codec.BASES.index(b) for b in ("real", "complex")]
    assert [mav.COSIM_INDEX_CODING_FIXED, mav.COSIM_INDEX_CODING_BITMAP, mav.COSIM_INDEX_CODING_ENUMERATIVE] == [0, 1, 2]
    assert codec.INDEX_CODINGS == ("fixed", "bitmap", "enumerative")
    assert [mav.COSIM_VALUE_CODING_FLOAT32, mav.COSIM_VALUE_CODING_FLOAT16, mav.COSIM_VALUE_CODING_UNIFORM] == [0, 1, 2]
    assert codec.VALUE_CODINGS == ("float32", "float16", "uniform")
    assert mav.MAVLink_sparse_control_message.unpacker.size == 255
    assert mav.MAVLink_sparse_control_message.lengths[-1] == CHUNK_BYTES


def test_frame_size_is_header_plus_packed_data():
    """Wire bytes = 10 header + 20 fixed fields + ceil(data_bits/8) (minus truncated zeros) + 2 CRC."""
    pkt = encode(golden_theta(), "real", CodecConfig("auto", "uniform", 12))
    (frame,) = FrameCodec().control_frames(1, pkt)
    assert len(frame) <= 10 + 20 + len(pkt.data) + 2 and len(frame) > 10 + 20 + 2


def complex_theta(rng, m=127, s=60) -> np.ndarray:
    theta = np.zeros(2 * m + 1, dtype=complex)
    for j in rng.choice(m + 1, s, replace=False):
        c = complex(rng.normal(), 0.0 if j == 0 else rng.normal())
        theta[m + j], theta[m - j] = c, c.conjugate()
    return theta


def test_fragments_reassemble_in_any_order():
    rng = np.random.default_rng(1)
    theta = complex_theta(rng)
    pkt = encode(theta, "complex", CodecConfig("bitmap", "float32"))
    tx, rx = FrameCodec(), FrameCodec()
    frames = tx.control_frames(5, pkt)
    assert len(frames) == -(-len(pkt.data) // CHUNK_BYTES) > 1
    for order in (range(len(frames)), reversed(range(len(frames))), rng.permutation(len(frames))):
        ra = Reassembler()
        results = [reassemble(ra, rx.parse(frames[i])) for i in order]
        assert results[:-1] == [None] * (len(frames) - 1)
        assert dataclasses.replace(results[-1]) == dataclasses.replace(pkt, dropped=())
        assert np.allclose(decode(results[-1]), theta, rtol=2 ** -24, atol=0)


def test_reassembler_keeps_competing_candidates_and_ignores_duplicates():
    """A fragment with another header or other bytes does not poison the genuine packet: it competes, and
    every combination it makes possible is offered (the receiver keeps the first that decodes)."""
    pkt = encode(complex_theta(np.random.default_rng(2)), "complex", CodecConfig("bitmap", "float32"))
    tx, rx, ra = FrameCodec(), FrameCodec(), Reassembler()
    ra.reset(9)
    g = [rx.parse(f) for f in tx.control_frames(9, pkt)]
    assert len(g) == 3
    other = tx.control_frames(9, dataclasses.replace(pkt, scale=0.0, n_support=pkt.n_support - 1))
    assert ra.add(rx.parse(other[0]), "forged-header") == (True, [])
    spoof1 = dataclasses.replace(g[1], seq=99, fragment=dataclasses.replace(g[1].fragment, chunk=bytes(CHUNK_BYTES)))
    assert ra.add(g[0], "g0") == (True, []) and ra.add(g[0], "g0-copy") == (False, [])   # a copy adds nothing
    assert ra.add(spoof1, "spoof1") == (True, []) and ra.add(g[1], "g1") == (True, [])
    for i in range(5):                               # at most MAX_VARIANTS chunks per index are kept
        extra = dataclasses.replace(g[1].fragment, chunk=bytes([i + 1]) * CHUNK_BYTES)
        assert ra.add(dataclasses.replace(g[1], seq=99, fragment=extra), f"x{i}")[0] is (i == 0)
    stored, offered = ra.add(g[2], "g2")
    assert stored
    assert [tags for _, tags in offered] == [("g0", "g1", "g2"), ("g0", "spoof1", "g2"), ("g0", "x0", "g2")]
    assert offered[0][0] == dataclasses.replace(pkt, dropped=())     # consecutive sequence numbers first
    with pytest.raises(ValueError):
        ra.add(rx.parse(tx.state_frame(9, [0.0])))


def test_state_frame_keeps_double_precision():
    x = np.array([np.pi, -1e-300, 1e300, 2.0 ** -1074] + [0.1] * 12)
    parsed = FrameCodec().parse(FrameCodec().state_frame(3, x))
    assert parsed.message == "PLANT_STATE" and np.array_equal(parsed.x, x)
    with pytest.raises(ValueError):
        FrameCodec().state_frame(3, np.zeros(17))
    with pytest.raises(ValueError):
        FrameCodec().state_frame(3, [np.nan])


def recrc(frame: bytearray, crc_extra: int) -> bytes:
    end = 10 + frame[1]
    crc = mav.x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([crc_extra]))
    frame[end:end + 2] = crc.crc.to_bytes(2, "little")
    return bytes(frame)


def test_parse_errors_name_reason_and_field():
    pkt = encode(golden_theta(), "real", CodecConfig())
    (good,) = FrameCodec().control_frames(1, pkt)
    heartbeat = mav.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3).pack(mav.MAVLink(None))
    extra = mav.MAVLink_sparse_control_message.crc_extra

    def patched(offset, value):
        f = bytearray(good)
        f[offset] = value
        return recrc(f, extra)

    cases = [
        (b"", R.LENGTH, "header"), (good[:11], R.LENGTH, "header"), (b"\xfe" + good[1:], R.BAD_FIELD, "magic"),
        (good[:-1], R.LENGTH, "len"), (good + b"\0", R.LENGTH, "len"),
        (good[:2] + b"\x02" + good[3:], R.BAD_FIELD, "incompat_flags"),
        (heartbeat, R.UNKNOWN_MESSAGE, "msgid"),
        (good[:-1] + bytes([good[-1] ^ 1]), R.CRC, "checksum"),
        (patched(10 + 14, 9), R.BAD_FIELD, "basis"),          # payload offsets: k 0, scale 4, n_coeffs 8,
        (patched(10 + 15, 9), R.BAD_FIELD, "index_coding"),   # n_support 10, data_bits 12, basis 14, index 15,
        (patched(10 + 16, 9), R.BAD_FIELD, "value_coding"),   # value 16, bits 17, frag 18/19, data 20
        (patched(10 + 18, 1), R.BAD_FIELD, "frag_index"),
        (patched(10 + 19, 2), R.BAD_FIELD, "frag_count"),
    ]
    for datagram, reason, field in cases:
        with pytest.raises(FrameError) as err:
            FrameCodec().parse(datagram)
        assert (err.value.reason, err.value.field) == (reason, field), datagram.hex()
    state_long = bytearray(FrameCodec().state_frame(1, np.ones(16), plan_first=2**31))
    full = mav.MAVLink_plant_state_message.unpacker.size               # 137: x, k, n_states, plan_first
    assert state_long[1] == full
    state_long[1] += 1
    state_long[10 + full:10 + full] = b"\0"
    with pytest.raises(FrameError) as err:
        FrameCodec().parse(recrc(state_long, mav.MAVLink_plant_state_message.crc_extra))
    assert (err.value.reason, err.value.field) == (R.LENGTH, "payload")


# --------------------------------------------------------------------------------------------- signing

def signed_frames(n=3, key=KEY, ts=TIMESTAMP, **kw) -> list[bytes]:
    tx = FrameCodec(signing_key=key, timestamp=ts, **kw)
    return [tx.state_frame(k, [float(k)]) for k in range(n)]


def rejects(rx: FrameCodec, frame: bytes) -> FrameErrorReason:
    with pytest.raises(FrameError) as err:
        rx.parse(frame)
    return err.value.reason


def test_signing_rejects_unsigned_wrong_key_tampered_and_replayed():
    rx = FrameCodec(signing_key=KEY, clock=at())
    assert rejects(rx, FrameCodec().state_frame(0, [1.0])) is R.UNSIGNED
    assert rejects(rx, signed_frames(1, key=b"\x01" * 32)[0]) is R.BAD_SIGNATURE
    good = signed_frames(3)
    for i in range(len(good[0])):
        for bit in (0x01, 0x80):
            f = bytearray(good[0])
            f[i] ^= bit
            rejects(rx, bytes(f))
    assert rx.parse(good[0]).timestamp == TIMESTAMP
    assert rejects(rx, good[0]) is R.DUPLICATE
    assert rx.parse(good[2]).x == (2.0,)
    assert rx.parse(good[1]).x == (1.0,)            # reordered inside the window: accepted, once
    assert rejects(rx, good[1]) is R.DUPLICATE


def test_freshness_against_the_local_clock_survives_restarts():
    """A freshly started receiver refuses frames older (or newer) than its clock ± the window: yesterday's,
    last year's and timestamp 0 are LATE (genuinely signed, too old to take: delayed or replayed past the
    window), one ahead of the window is REPLAY; the window is stated in signing units (10 us)."""
    w = 200_000
    now = 10 ** 14                               # ≈ 2046 in signing time
    rx = FrameCodec(signing_key=KEY, clock=at(now), replay_window=w)
    for ts in (0, 1, now - 86_400 * 100_000, now - 365 * 86_400 * 100_000, now - w - 1):
        assert rejects(rx, signed_frames(1, ts=ts)[0]) is R.LATE, ts
    assert rejects(rx, signed_frames(1, ts=now + w + 1)[0]) is R.REPLAY
    for ts in (now - w, now + w):
        assert rx.parse(signed_frames(1, ts=ts, link_id=ts % 7)[0]).signed


def test_replay_window_slides_and_stays_bounded():
    win = ReplayWindow(100)
    for ts in (1000, 990, 1001, 950):
        assert win.refuse(ts) is None
        win.commit(ts)
    assert win.refuse(990) == "duplicate" and win.refuse(1001) == "duplicate"
    assert win.refuse(900) == "behind" and win.refuse(960) is None
    for ts in range(2000, 2000 + 3 * MAX_SEEN):
        win.commit(ts)
    assert len(win.seen) <= MAX_SEEN
    assert win.refuse(2000) == "behind" and win.refuse(2000 + 3 * MAX_SEEN) is None


def test_forged_frames_do_not_disturb_genuine_ones():
    rx = FrameCodec(signing_key=KEY, clock=at())
    genuine = signed_frames(4)
    assert rx.parse(genuine[0]).signed
    forger = FrameCodec(signing_key=b"\xee" * 32, timestamp=TIMESTAMP + 10)
    for link_id in (0, 1):
        forged = FrameCodec(signing_key=b"\xee" * 32, timestamp=2 ** 48 - 2, link_id=link_id).state_frame(9, [0.0])
        assert rejects(rx, forged) is R.BAD_SIGNATURE
    # a genuine frame whose timestamp was rewritten to the maximum: signature no longer verifies
    f = bytearray(genuine[1])
    f[-12:-6] = b"\xff" * 6
    assert rejects(rx, bytes(f)) is R.BAD_SIGNATURE
    assert rejects(rx, forger.state_frame(9, [0.0])) is R.BAD_SIGNATURE
    assert [rx.parse(g).x for g in genuine[1:]] == [(1.0,), (2.0,), (3.0,)]


def test_signing_streams_are_per_sysid_compid_link():
    rx = FrameCodec(signing_key=KEY, clock=at())
    a = signed_frames(2, link_id=0)
    b = signed_frames(2, link_id=1)                 # same timestamps, other stream: accepted
    c = signed_frames(1, system_id=2)
    for f in (a[0], b[0], c[0], a[1], b[1]):
        assert rx.parse(f).signed
    for f in (a[0], b[1], c[0]):
        assert rejects(rx, f) is R.DUPLICATE
    stale = signed_frames(1, ts=TIMESTAMP - 300_000, link_id=5)[0]   # new stream, 3 s behind the clock
    assert rejects(rx, stale) is R.LATE


def test_the_signing_clock_does_not_step_back_with_the_wall_clock(monkeypatch):
    """Signing time is the wall clock at start plus the monotonic clock since: a wall clock stepped back an
    hour (or forward) mid-run moves it neither way."""
    import time as _time

    from channel import framing
    before = framing.signing_time_now()
    real = _time.time
    monkeypatch.setattr(framing.time, "time", lambda: real() - 3600.0)
    after = framing.signing_time_now()
    assert 0 <= after - before < 100_000                 # < 1 s of signing units, not −3600 s


def test_a_delayed_genuine_frame_is_late_not_a_replay():
    """A signed frame that arrives after the window (a 2 s stall of a forwarder, say) is counted late."""
    from channel.receive import Expected, Receiver
    tx_clock, rx_clock = [TIMESTAMP], [TIMESTAMP]
    tx = FrameCodec(1, 1, signing_key=KEY, clock=lambda: tx_clock[0])
    rx = Receiver(Expected("PLANT_STATE", (1, 1), n_states=2), KEY, lambda: rx_clock[0], 200_000)
    frame = tx.state_frame(0, np.array([1.0, 2.0]))
    rx_clock[0] += 250_000                               # it arrives 2.5 s later: past the ±2 s window
    out = rx.feed(frame)
    assert (out.kind, out.reason) == ("late", "timestamp")


def test_wall_clock_signing_timestamps_increase():
    tx = FrameCodec(signing_key=KEY)
    rx = FrameCodec(signing_key=KEY)
    stamps = [rx.parse(tx.state_frame(k, [0.0])).timestamp for k in range(5)]
    assert stamps == sorted(set(stamps))


# --------------------------------------------------------------------------------------------- mavutil

def test_mavutil_udpin_receives_our_frames():
    name = install_mavutil_dialect()
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect=name)
    try:
        port = conn.port.getsockname()[1]
        pkt = encode(golden_theta(), "real", CodecConfig("auto", "uniform", 12))
        (frame,) = FrameCodec().control_frames(77, pkt)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(frame, ("127.0.0.1", port))
        msg = conn.recv_match(type="SPARSE_CONTROL", blocking=True, timeout=5)
        assert msg is not None and msg.k == 77 and msg.data_bits == pkt.data_bits
        assert bytes(msg.data[:len(pkt.data)]) == pkt.data and msg.scale == pkt.scale
    finally:
        conn.close()


if __name__ == "__main__":
    GOLDEN.mkdir(exist_ok=True)
    for name, frames in golden_frames().items():
        (GOLDEN / f"{name}.hex").write_text("".join(f.hex() + "\n" for f in frames))
        print("wrote", GOLDEN / f"{name}.hex")
