"""The shared receive path (channel.receive.Receiver): each class of hostile datagram gets its outcome, costs
no more than a header check, and never disturbs the genuine sender's packet."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import channel.receive as receive
from channel.codec import CodecConfig, encode
from channel.dialect import cosim_ncs as mav
from channel.framing import FrameCodec
from channel.receive import OUTCOMES, Expected, Receiver

CTRL, SENSOR = (1, 1), (2, 1)
N = 101
CODEC = CodecConfig("auto", "uniform", 12)


def theta_of(rng, s=8, n=N) -> np.ndarray:
    m = n // 2
    theta = np.zeros(n, complex)
    for j in rng.choice(m + 1, s, replace=False):
        c = complex(rng.normal(), 0.0 if j == 0 else rng.normal())
        theta[m + j], theta[m - j] = c, np.conj(c)
    return theta


def control_rx(**kw) -> Receiver:
    return Receiver(Expected("SPARSE_CONTROL", CTRL, N, "complex", CODEC, **kw))


def raw_control(k, n_coeffs=N, n_support=40, data_bits=2000, frag_count=None, sysid=1, data=b"\x55" * 235):
    """A SPARSE_CONTROL frame built with the dialect itself: any field values, a valid CRC."""
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    count = frag_count if frag_count is not None else max(1, -(-(-(-data_bits // 8)) // 235))
    chunk = data[:min(235, -(-data_bits // 8))].ljust(235, b"\0")
    return m.sparse_control_encode(k, n_coeffs, 1, 1, 2, 12, n_support, 1.0, data_bits, 0, count, chunk).pack(m)


def test_every_datagram_gets_one_counted_outcome():
    rng = np.random.default_rng(1)
    tx = FrameCodec(*CTRL)
    rx = control_rx()
    rx.begin(5)
    fed = [tx.control_frames(5, encode(theta_of(rng), "complex", CODEC))[0], b"", b"\xfd" * 40, bytes(300),
           tx.control_frames(6, encode(theta_of(rng), "complex", CODEC))[0], tx.state_frame(5, [1.0])]
    kinds = [rx.feed(d).kind for d in fed]
    assert kinds == ["complete", "rejected", "rejected", "rejected", "rejected", "rejected"]
    assert sum(rx.counts.values()) == len(fed) and set(rx.counts) == set(OUTCOMES)
    assert rx.rejected_by["future_period"] == 1 and rx.rejected_by["unexpected_message"] == 1


def test_a_header_that_cannot_be_ours_costs_no_decode(monkeypatch):
    """Decode amplification: N = 65535 (or any other N, codings, widths or sizes the sender's codec cannot
    produce) is refused on the header, before reassembly or decode."""
    def no_decode(_):
        raise AssertionError("decode called on a packet whose header is not ours")
    monkeypatch.setattr(receive, "decode", no_decode)
    rx = control_rx()
    rx.begin(3)
    cases = {"n_coeffs": raw_control(3, n_coeffs=65535, n_support=30000, data_bits=65535),
             "data_bits": raw_control(3, n_support=40, data_bits=1999)}
    for field, frame in cases.items():
        out = rx.feed(frame)
        assert (out.kind, out.reason) == ("rejected", f"header({field})")
    good = encode(theta_of(np.random.default_rng(2)), "complex", CODEC)
    for change in (dict(basis="real"), dict(value_coding="float32", value_bits=32),
                   dict(value_bits=13), dict(n_support=52), dict(data_bits=good.data_bits + 8)):
        bad = dataclasses.replace(good, **change)
        if "data_bits" in change:
            bad = dataclasses.replace(bad, data=bad.data + b"\0")
        out = rx.feed(FrameCodec(*CTRL).control_frames(3, bad)[0])
        assert out.kind == "rejected" and out.reason.startswith("header("), (change, out)


def test_spoofed_fragments_do_not_poison_the_genuine_packet():
    """Reassembly poisoning: a forged fragment for the current k (another header, or the same header with
    other bytes) arriving first, and a forged complete packet that does not decode, leave the genuine
    packet to complete."""
    rng = np.random.default_rng(3)
    dense = CodecConfig("bitmap", "float32")
    rx = Receiver(Expected("SPARSE_CONTROL", CTRL, 255, "real", dense))
    genuine_theta = rng.normal(size=255)
    g = FrameCodec(*CTRL).control_frames(7, encode(genuine_theta, "real", dense))
    assert len(g) > 1
    rx.begin(7)
    forger = FrameCodec(*CTRL)
    forger._mav.seq = 77                             # the forger does not know the controller's frame counter
    forged = forger.control_frames(7, encode(genuine_theta + 1.0, "real", dense))
    assert rx.feed(forged[0]).kind == "accepted"     # same header, other data: a competing candidate
    for f in g:
        out = rx.feed(f)
    assert out.kind == "complete"
    np.testing.assert_array_equal(out.value, genuine_theta.astype(np.float32))
    theta_hat, revised = rx.close()
    assert revised == {} and theta_hat is out.value


def test_a_complete_candidate_that_fails_to_decode_is_rejected_and_the_genuine_one_wins():
    rng = np.random.default_rng(4)
    rx = control_rx()
    rx.begin(2)
    good = encode(theta_of(rng), "complex", CODEC)
    # same header, data whose quantiser codes exceed 2L: passes the header check, fails decode
    junk = dataclasses.replace(good, data=b"\xff" * len(good.data))
    out = rx.feed(FrameCodec(*CTRL).control_frames(2, junk)[0])
    assert out.kind == "rejected" and out.reason.startswith("codec(")
    assert rx.feed(FrameCodec(*CTRL).control_frames(2, good)[0]).kind == "complete"


def test_fragments_of_a_packet_that_failed_to_decode_move_to_rejected_at_close():
    dense = CodecConfig("bitmap", "float32")
    rx = Receiver(Expected("SPARSE_CONTROL", CTRL, 255, "real", dense))
    pkt = encode(np.random.default_rng(5).normal(size=255), "real", dense)
    bits = int.from_bytes(pkt.data, "big")
    shift = 8 * len(pkt.data) - 255 - 32                       # value 0 follows the 255-bit bitmap
    bits = bits & ~(0xFFFFFFFF << shift) | (0x7FC00000 << shift)  # ... and is now a NaN
    bad = dataclasses.replace(pkt, data=bits.to_bytes(len(pkt.data), "big"))
    frames = FrameCodec(*CTRL).control_frames(4, bad)
    rx.begin(4)
    kinds = [rx.feed(f, tag=i).kind for i, f in enumerate(frames)]
    assert kinds == ["accepted"] * (len(frames) - 1) + ["rejected"]
    theta_hat, revised = rx.close()
    assert theta_hat is None and revised == {i: "codec(values)" for i in range(len(frames) - 1)}
    assert rx.counts["accepted"] == 0 and rx.counts["rejected"] == len(frames)


def test_sender_ids_source_and_copies():
    rng = np.random.default_rng(6)
    rx = control_rx(source=("127.0.0.1", 4000))
    rx.begin(1)
    frame = FrameCodec(*CTRL).control_frames(1, encode(theta_of(rng), "complex", CODEC))[0]
    other_ids = FrameCodec(9, 1).control_frames(1, encode(theta_of(rng), "complex", CODEC))[0]
    assert (rx.feed(frame, source=("127.0.0.1", 5000)).kind, rx.foreign_by) == ("foreign", {"source": 1})
    assert rx.feed(other_ids, source=("127.0.0.1", 4000)).reason == "peer_id"
    assert rx.feed(frame, source=("127.0.0.1", 4000)).kind == "complete"
    assert rx.feed(frame, source=("127.0.0.1", 4000)).kind == "duplicate"


def test_state_receiver_checks_n_states_and_the_period_window():
    tx = FrameCodec(*SENSOR)
    rx = Receiver(Expected("PLANT_STATE", SENSOR, n_states=2))
    rx.window(10, 11)
    assert rx.feed(tx.state_frame(10, [1.0, 2.0])).kind == "accepted"
    assert rx.feed(tx.state_frame(11, [1.0, 2.0, 3.0])).reason == "header(n_states)"
    assert rx.feed(tx.state_frame(2**32 - 1, [1.0, 2.0])).reason == "future_period"
    late = rx.feed(tx.state_frame(9, [5.0, 6.0]))
    assert late.kind == "late" and late.value.tolist() == [5.0, 6.0]


def test_signed_receiver_takes_reordered_fragments_once_and_refuses_old_ones():
    key = bytes(range(32))
    now = [10 ** 12]
    clock = lambda: now[0]  # noqa: E731
    dense = CodecConfig("bitmap", "float32")
    tx = FrameCodec(*CTRL, signing_key=key, clock=clock)
    rx = Receiver(Expected("SPARSE_CONTROL", CTRL, 255, "real", dense), key, clock, replay_window=1000)
    rng = np.random.default_rng(7)
    frames = tx.control_frames(0, encode(rng.normal(size=255), "real", dense))
    rx.begin(0)
    kinds = [rx.feed(f).kind for f in reversed(frames)]          # reordered: all taken
    assert kinds == ["accepted"] * (len(frames) - 1) + ["complete"]
    assert rx.feed(frames[0]).kind == "duplicate"
    now[0] += 5000                                               # later than the window
    rx.close()
    rx.begin(1)
    out = rx.feed(frames[1])                                     # genuine, past the window: late, never taken
    assert (out.kind, out.reason) == ("late", "timestamp")


def test_expected_needs_its_shape():
    with pytest.raises(ValueError):
        Expected("SPARSE_CONTROL", CTRL)
    with pytest.raises(ValueError):
        Expected("PLANT_STATE", SENSOR)


def test_a_flood_of_plausible_fragments_for_one_period_is_held_in_bounded_memory():
    """Thousands of forged fragments of the current period that pass every header check (other data, or
    other supports): the receiver keeps at most MAX_CANDIDATES headers × MAX_VARIANTS chunks per index, and
    the genuine packet arriving after the flood still completes."""
    dense = CodecConfig("bitmap", "float32")
    rx = Receiver(Expected("SPARSE_CONTROL", CTRL, 255, "real", dense))
    rx.begin(0)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(8)
    for i in range(4000):
        s = int(rng.integers(1, 256))                 # a consistent header: bitmap + s float32 values
        bits = 255 + 32 * s
        count = -(-(-(-bits // 8)) // 235)
        chunk = bytes(rng.integers(0, 256, 235, dtype=np.uint8))
        frame = m.sparse_control_encode(0, 255, 0, 1, 0, 32, s, 0.0, bits, int(rng.integers(0, count)), count,
                                        chunk).pack(m)
        assert rx.feed(frame).kind in ("accepted", "ignored", "rejected")
    held = sum(len(v) for c in rx.reassembler._cands for v in c.variants.values())
    assert len(rx.reassembler._cands) <= receive.MAX_CANDIDATES and len(rx._tags) == held
    assert held <= receive.MAX_CANDIDATES * receive.MAX_VARIANTS * 35
    theta = rng.normal(size=255)
    for f in FrameCodec(*CTRL).control_frames(0, encode(theta, "real", dense)):
        out = rx.feed(f)
    assert out.kind == "complete"
    np.testing.assert_array_equal(out.value, theta.astype(np.float32))
    assert sum(rx.counts.values()) == 4000 + len(FrameCodec(*CTRL).control_frames(0, encode(theta, "real", dense)))
