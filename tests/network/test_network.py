"""NetworkChannel: θ[k] over encode → MAVLink frames → Link → parse/reassemble → decode, with accounting."""
from __future__ import annotations

import math

import numpy as np
import pytest

from channel.codec import CodecConfig, encode
from channel.framing import FrameCodec
from channel.link import LinkConfig
from cosim.network.channel import NetworkChannel
from cosim.network.keys import CHANNEL_HELP, CHANNEL_KEYS
from cosim.network.settings import CONTROLLER_ID, check_channel_key, load_signing_key
from tests.keys import write_key

T = 2 * math.pi
N = 101
M = N // 2
KEY = bytes(range(32))


def sparse_complex(rng, pairs=(3, 7, 12, 30), dense=False) -> np.ndarray:
    """Conjugate-symmetric θ ∈ C^101 with the given m > 0 nonzero (or every entry, dense=True)."""
    half = np.zeros(M + 1, dtype=complex)
    ms = np.arange(M + 1) if dense else np.array(pairs)
    half[ms] = rng.normal(size=ms.size) + 1j * rng.normal(size=ms.size)
    half[0] = half[0].real
    return np.concatenate([np.conj(half[:0:-1]), half])


def sparse_real(rng, k=6, dense=False) -> np.ndarray:
    theta = np.zeros(N)
    idx = np.arange(N) if dense else rng.choice(N, k, replace=False)
    theta[idx] = rng.normal(size=idx.size) * 10
    return theta


def channel(basis="complex", codec=None, link=None, **kw) -> NetworkChannel:
    return NetworkChannel(N, basis, T, codec or CodecConfig(), link or LinkConfig(), **kw)


def assert_balanced(ch: NetworkChannel) -> dict:
    t = ch.totals()
    assert t["balanced"] and t["sent"] == t["delivered"] + t["late"] + t["lost"] + t["rejected"]
    assert t["sent"] == ch.link.stats.sent - sum(t["foreign"].values())
    return t


def values(theta: np.ndarray, basis: str) -> np.ndarray:
    """The real values the codec sends (Re/Im of m = 0..M, or θ itself)."""
    return theta if basis == "real" else np.concatenate([theta[M:].real, theta[M:].imag])


# ------------------------------------------------------------------------------------------ ideal link
@pytest.mark.parametrize("basis", ["complex", "real"])
def test_ideal_float32_is_exact_to_float32(basis):
    rng = np.random.default_rng(1)
    ch = channel(basis)
    for k in range(20):
        theta = sparse_complex(rng) if basis == "complex" else sparse_real(rng)
        arrival = ch.transfer(k, theta)
        hat = arrival.theta_hat
        assert arrival.at_s == 0.0                     # an ideal link delivers at the send time, kT
        assert hat.dtype == theta.dtype and hat.shape == theta.shape
        np.testing.assert_array_equal(values(hat, basis), values(theta, basis).astype(np.float32))
        if basis == "complex":
            np.testing.assert_array_equal(hat, np.conj(hat[::-1]))
        rec = ch.periods[k]
        assert rec.status == "applied" and not rec.dropout and rec.quant_error < 1e-6 * np.linalg.norm(theta)
        assert all(f.fate == "delivered" for f in rec.frames)
    t = assert_balanced(ch)
    assert t["delivered"] == t["sent"] == 20 and t["dropout_periods"] == 0


@pytest.mark.parametrize("basis", ["complex", "real"])
@pytest.mark.parametrize("b", [4, 8, 12, 24])
def test_uniform_error_within_codec_bound(basis, b):
    rng = np.random.default_rng(b)
    ch = channel(basis, CodecConfig("auto", "uniform", b))
    levels = (1 << (b - 1)) - 1
    for k in range(10):
        theta = sparse_complex(rng) if basis == "complex" else sparse_real(rng)
        v = values(theta, basis)
        peak = float(np.max(np.abs(v)))
        S = np.float32(peak)
        S = float(S if float(S) >= peak else np.nextafter(S, np.float32(np.inf)))   # max|v| rounded up
        hat = ch.transfer(k, theta).theta_hat
        assert np.max(np.abs(values(hat, basis) - v)) <= S / (2 * levels) + 4 * 2.0**-53 * S
        assert ch.periods[k].value_bits == b
    assert_balanced(ch)


# ------------------------------------------------------------------------------------------ loss
def test_independent_loss_dropout_exactly_on_lost_periods():
    """A period whose packet lost a frame delivers nothing (the actuator's pre-arrival rule plays)."""
    rng = np.random.default_rng(7)
    ch = channel(link=LinkConfig(loss=0.2, seed=11))
    lost_periods = 0
    for k in range(200):
        theta = sparse_complex(rng, pairs=rng.choice(np.arange(1, M + 1), 4, replace=False))
        arrival = ch.transfer(k, theta)
        rec = ch.periods[k]
        any_lost = any(ch.link.fate(f.id).state == "lost" for f in rec.frames)
        assert rec.dropout == any_lost
        if any_lost:
            lost_periods += 1
            assert rec.status == "incomplete" and rec.quant_error is None and rec.arrival_s is None
            assert arrival.theta_hat is None and arrival.at_s is None
        else:
            np.testing.assert_allclose(arrival.theta_hat, theta, rtol=1e-6, atol=1e-6)
            assert arrival.at_s == rec.arrival_s == 0.0
    t = assert_balanced(ch)
    assert t["dropout_periods"] == lost_periods == t["lost"] == t["lost_by_cause"]["random"]
    assert 20 < lost_periods < 60
    assert ch.summary()["dropout_periods"] == lost_periods


# ------------------------------------------------------------------------------------------ rate, budget
@pytest.mark.parametrize("deadline", [0.0, 0.3, 0.5, T])
def test_tight_rate_late_iff_serialisation_exceeds_deadline(deadline):
    rate = 2000.0
    rng = np.random.default_rng(3)
    ch = channel(link=LinkConfig(rate_bps=rate), deadline_s=deadline)
    for k in range(30):
        n_pairs = int(rng.integers(1, 8))
        ch.transfer(k, sparse_complex(rng, pairs=rng.choice(np.arange(1, M + 1), n_pairs, replace=False)))
    ch.transfer(30, np.zeros(N, complex))  # one more period so late frames of period 29 are processed
    for rec in ch.periods[:30]:
        (fr,) = rec.frames                  # one fragment each; the line is idle again at every kT
        tx = (fr.n_bytes + 28) * 8 / rate
        assert rec.wire_bits == (fr.n_bytes + 28) * 8
        assert tx < T
        on_time = tx <= deadline
        assert fr.fate == ("delivered" if on_time else "late")
        assert rec.dropout == (not on_time)
        assert fr.t_arrival == pytest.approx(rec.k * T + tx, abs=1e-9)
        assert rec.arrival_s == (pytest.approx(tx, abs=1e-9) if on_time else None)   # θ̂ acts from its arrival
    assert_balanced(ch)


def test_queueing_when_frames_take_longer_than_a_period():
    """Dense vectors at a rate too low for them: the FIFO line backs up; arrival times follow the queue."""
    rng = np.random.default_rng(5)
    rate = 600.0
    ch = channel("real", link=LinkConfig(rate_bps=rate), deadline_s=T)
    periods = 8
    for k in range(periods):
        ch.transfer(k, sparse_real(rng, dense=True))
    sent_bits = 0
    expected = []
    for rec in ch.periods:
        for fr in rec.frames:                       # all fragments queued at kT behind earlier ones
            sent_bits += (fr.n_bytes + 28) * 8
            expected.append(sent_bits / rate)       # one busy period from t = 0: the line never idles
        assert expected[-1] > (rec.k + 1) * T       # the backlog grows
    frames = [fr for rec in ch.periods for fr in rec.frames]
    arrived = [(fr, t) for fr, t in zip(frames, expected) if fr.t_arrival is not None]
    assert arrived and all(fr.t_arrival == pytest.approx(t, abs=1e-9) for fr, t in arrived)
    for fr, t in zip(frames, expected):
        if t <= fr.k * T + T:
            assert fr.fate == "delivered"
        elif t <= (periods - 1) * T + T:
            assert fr.fate == "late"
    t = assert_balanced(ch)
    assert t["delivered"] > 0 and t["late"] > 0
    assert t["lost_in_flight"] == sum(1 for fr, e in zip(frames, expected) if e > periods * T) > 0
    assert t["lost_by_cause"]["in_flight"] == t["lost_in_flight"]


def test_queue_limit_tail_drops():
    rng = np.random.default_rng(5)
    ch = channel("real", link=LinkConfig(rate_bps=600.0, queue_bytes=400), deadline_s=T)
    for k in range(6):
        ch.transfer(k, sparse_real(rng, dense=True))
    t = assert_balanced(ch)
    assert t["lost_by_cause"].get("queue", 0) > 0


@pytest.mark.parametrize("value_coding", ["float32", "uniform"])
def test_budget_bounds_every_payload(value_coding):
    rng = np.random.default_rng(9)
    budget = 150
    ch = channel(codec=CodecConfig("auto", value_coding, 12, budget_bits=budget))
    for k in range(20):
        ch.transfer(k, sparse_complex(rng, pairs=rng.choice(np.arange(1, M + 1), 8, replace=False)))
    assert all(p.payload_bits <= budget for p in ch.periods)
    assert all(p.n_sent + p.dropped == p.n_nonzero == 8 for p in ch.periods)
    dropped = sum(p.dropped for p in ch.periods)
    assert ch.summary()["budget_dropped_groups"] == dropped
    if value_coding == "float32":           # 8 pairs = 16·32 bits: whole pairs must go
        assert dropped > 0 and all(p.n_sent <= 4 for p in ch.periods)
    else:                                   # uniform trades value bits against dropped pairs
        assert all(p.value_bits < 12 or p.dropped > 0 for p in ch.periods)
    assert_balanced(ch)


def test_budget_too_small_for_an_empty_bitmap_is_a_setup_error():
    with pytest.raises(ValueError, match="budget_bits"):
        channel(codec=CodecConfig("bitmap", budget_bits=10))


# ------------------------------------------------------------------------------------------ corruption
def test_corrupt_everything_rejected_no_exception():
    rng = np.random.default_rng(2)
    ch = channel(link=LinkConfig(corrupt=1.0, seed=4), dropout="zero")
    for k in range(50):
        assert ch.transfer(k, sparse_complex(rng, dense=k % 5 == 0)).theta_hat is None
    t = assert_balanced(ch)
    assert t["rejected"] == t["sent"] and t["delivered"] == 0 and t["dropout_periods"] == 50
    reasons = t["rejected_by_reason"]
    assert sum(reasons.values()) == t["sent"]
    assert reasons.get("crc(checksum)", 0) > 0.5 * t["sent"]     # a few flips hit len/magic/msgid first


def test_encode_error_applies_dropout():
    ch = channel("real")
    ch.transfer(0, np.ones(N))
    assert ch.transfer(1, np.full(N, np.inf)).theta_hat is None
    assert ch.periods[1].status == "encode_error" and ch.periods[1].dropout
    assert_balanced(ch)


def test_command_sent_after_the_state_and_the_compute_time():
    """θ[k] leaves at kT + send_s and arrives after the link's serialisation; a send past T is an overrun."""
    rate = 8000.0
    ch = channel("real", link=LinkConfig(rate_bps=rate, delay_s=0.05))
    theta = np.zeros(N)
    theta[3] = 1.0
    a = ch.transfer(0, theta, send_s=0.2)
    (fr,) = ch.periods[0].frames
    assert a.at_s == pytest.approx(0.2 + (fr.n_bytes + 28) * 8 / rate + 0.05, abs=1e-12)
    assert ch.periods[0].send_s == 0.2
    b = ch.transfer(1, theta, send_s=T)
    assert b.theta_hat is None and ch.periods[1].status == "compute_overrun" and not ch.periods[1].frames
    assert_balanced(ch)


# ------------------------------------------------------------------------------------------ signing
def test_signing_verified_and_forgeries_rejected():
    """Frames forged with a wrong key (and a huge timestamp) or unsigned are rejected and do not lock out
    or disturb the genuine stream; a genuine frame replayed after the freshness window is refused as late (its
    signature verifies, its timestamp is too old: delayed or replayed, it is never taken)."""
    rng = np.random.default_rng(4)
    ch = channel(signing_key=KEY)
    forger = FrameCodec(*CONTROLLER_ID, signing_key=bytes(32 * [7]), timestamp=2**47)
    unsigned = FrameCodec(*CONTROLLER_ID)
    captured = []
    send = ch.link.send

    def tap(t, datagram, tag=None):           # a wiretap on the controller's sends
        captured.append(datagram)
        return send(t, datagram, tag)
    ch.link.send = tap
    for k in range(20):
        theta = sparse_complex(rng)
        if k in (5, 9):                       # forgeries for period k, arriving just before the genuine frame
            fake = encode(np.zeros(N, complex), "complex", CodecConfig())
            send(k * T, forger.control_frames(k, fake)[0])
            send(k * T, unsigned.control_frames(k, fake)[0])
        if k == 12:
            send(k * T, captured[3])   # replay of a genuine frame of period 3
        hat = ch.transfer(k, theta).theta_hat
        np.testing.assert_allclose(hat, theta, rtol=1e-6, atol=1e-6)
        assert ch.periods[k].status == "applied"
    t = assert_balanced(ch)
    assert t["delivered"] == t["sent"] == 20
    assert t["foreign"] == {"rejected:bad_signature(signature)": 2, "rejected:unsigned(incompat_flags)": 2,
                            "late:timestamp": 1}


def test_duplicates_counted_never_applied_twice():
    rng = np.random.default_rng(8)
    for key in (None, KEY):
        ch = channel(link=LinkConfig(duplicate=1.0, seed=1), signing_key=key)
        for k in range(10):
            theta = sparse_complex(rng, dense=k == 3)
            np.testing.assert_allclose(ch.transfer(k, theta).theta_hat, theta, rtol=1e-6, atol=1e-6)
        t = assert_balanced(ch)
        assert t["delivered"] == t["sent"] and t["duplicate"] == t["sent"]
        # signed: the replay window knows the timestamp; unsigned: the digest of the datagram
        assert t["duplicate_outcomes"] == {"duplicate": t["sent"]}


def test_signing_survives_reordering_within_the_deadline():
    """Fragments reordered inside the deadline are taken (the sliding anti-replay window), so a signed run
    has the dropouts of an unsigned one: none (strictly increasing timestamps gave 16 of 100)."""
    results = {}
    for key in (None, KEY):
        rng = np.random.default_rng(12)
        ch = channel(link=LinkConfig(reorder=0.5, reorder_delay_s=0.05, seed=4), signing_key=key, deadline_s=0.5)
        for k in range(100):
            ch.transfer(k, sparse_complex(rng, dense=True))
        t = assert_balanced(ch)
        assert ch.link.stats.reordered > 50
        results[key is not None] = (t["dropout_periods"], t["rejected"])
    assert results[True] == results[False] == (0, 0)


def test_spoofed_fragment_for_the_current_period_does_not_poison_it():
    """An unsigned forged first fragment of period k (another header, or the same header with other data),
    arriving first, no longer gets the genuine packet rejected: it is a competing candidate (counted
    foreign), and θ̂[k] is the genuine packet."""
    rng = np.random.default_rng(13)
    ch = channel(deadline_s=0.5)
    forger = FrameCodec(*CONTROLLER_ID)
    forger._mav.seq = 200                        # the forger does not know the controller's frame counter
    for k in range(6):
        theta = sparse_complex(rng, dense=True)
        fake = sparse_complex(rng, dense=True)
        if k % 2:
            fake[M + 5] = fake[M - 5] = 0.0      # one pair fewer: another header
        ch.link.send(k * T, forger.control_frames(k, encode(fake, "complex", CodecConfig()))[0])
        hat = ch.transfer(k, theta).theta_hat
        np.testing.assert_allclose(hat, theta, rtol=1e-6, atol=1e-6)
    t = assert_balanced(ch)
    assert t["delivered"] == t["sent"] and sum(t["foreign"].values()) == 6


def test_a_packet_whose_header_is_not_ours_costs_no_decode(monkeypatch):
    """Decode amplification: a forged packet claiming N = 65535 is refused on its header (counted foreign)."""
    import channel.receive as receive
    calls = []
    real = receive.decode
    monkeypatch.setattr(receive, "decode", lambda p: calls.append(p.n_coeffs) or real(p))
    ch = channel()
    big = np.zeros(65535)
    big[:3] = 1.0
    ch.link.send(0.0, FrameCodec(*CONTROLLER_ID).control_frames(0, encode(big, "real", CodecConfig()))[0])
    ch.transfer(0, sparse_complex(np.random.default_rng(1)))
    assert calls == [N] and ch.totals()["foreign"] == {"rejected:header(n_coeffs)": 1}


# ------------------------------------------------------------------------------------------ fragments
@pytest.mark.parametrize("basis", ["complex", "real"])
@pytest.mark.parametrize("reorder", [0.0, 0.5])
def test_dense_vectors_fragment_and_reassemble(basis, reorder):
    rng = np.random.default_rng(6)
    link = LinkConfig(reorder=reorder, reorder_delay_s=0.01, seed=2)
    ch = channel(basis, link=link, deadline_s=0.1)
    for k in range(10):
        theta = sparse_complex(rng, dense=True) if basis == "complex" else sparse_real(rng, dense=True)
        assert np.count_nonzero(values(theta, basis)) >= N
        hat = ch.transfer(k, theta).theta_hat
        assert ch.periods[k].n_frames >= 2
        np.testing.assert_array_equal(values(hat, basis), values(theta, basis).astype(np.float32))
    t = assert_balanced(ch)
    assert t["delivered"] == t["sent"] >= 20


# ------------------------------------------------------------------------------------------ sensor
def test_sense_ideal_is_identical_and_lost_state_is_held():
    ch = channel()
    for k in range(5):
        x = np.array([1.0 / 3.0 + k, -2e-7 * k])
        sensed = ch.sense(k, x)
        np.testing.assert_array_equal(sensed.x, x)
        assert sensed.at_s == 0.0
    ch = channel(state_link=LinkConfig(loss=0.5, seed=3), state_deadline_s=0.0)
    last = None
    for k in range(40):
        x = np.array([float(k), -float(k)])
        got = ch.sense(k, x).x
        fate = ch.state_link.fate(k).state
        if fate == "delivered":
            np.testing.assert_array_equal(got, x)
            last = x
        else:
            np.testing.assert_array_equal(got, last if last is not None else np.zeros(2))
    assert ch.state_counts["fresh"] + ch.state_link.stats.lost == 40


# ------------------------------------------------------------------------------------------ closed loop
def test_closed_loop_with_loss():
    from cosim.config import resolve
    from cosim.loop import run
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 30})
    ch = NetworkChannel(cfg.n_coeffs, cfg["basis.kind"], cfg["sim.period"], CodecConfig(),
                        LinkConfig(loss=0.2, seed=cfg["sim.seed"]))
    result = run(cfg, channel=ch)
    assert result.verdict in ("ok", "unstable")
    assert len(ch.periods) >= result.periods
    t = assert_balanced(ch)
    assert t["lost"] > 0
    s = ch.summary()
    assert s["dense_float32_bits"] == 32 * N and s["mean_wire_bits"] > s["mean_payload_bits"]
    assert s["bit_rate_bps"] == pytest.approx(s["mean_wire_bits"] / cfg["sim.period"])


# ------------------------------------------------------------------------------------------ config
def test_channel_keys_help_and_checks(tmp_path):
    assert set(CHANNEL_HELP) == set(CHANNEL_KEYS)
    for key, default in CHANNEL_KEYS.items():
        check_channel_key(key, default)
    assert check_channel_key("rate_bps", "none") is None
    assert check_channel_key("burst", [0.1, 0.5]) == (0.1, 0.5)
    assert check_channel_key("budget_bits", 200.0) == 200
    for key, bad in [("loss", 1.5), ("rate_bps", 0), ("dropout", "last"), ("value_bits", 30),
                     ("burst", [0.1]), ("index_coding", "huffman"), ("enabled", "yes"), ("deadline_s", -1)]:
        with pytest.raises(ValueError, match=rf"channel\.{key} = .*must be"):
            check_channel_key(key, bad)
    with pytest.raises(ValueError, match="unknown channel key"):
        check_channel_key("rate", 1)


def test_signing_key_files(tmp_path):
    raw, hexf, bad = tmp_path / "raw.key", tmp_path / "hex.key", tmp_path / "bad.key"
    write_key(raw, KEY)
    write_key(hexf, KEY, hex_text=True)
    write_key(bad, b"not a key")
    assert load_signing_key(raw) == KEY == load_signing_key(hexf)
    for path in (bad, tmp_path / "missing.key"):
        with pytest.raises(ValueError, match=rf"{path.name}.*32 raw bytes or 64 hex"):
            check_channel_key("signing_key_file", str(path))
    ch = NetworkChannel.from_config({"signing_key_file": str(hexf), "loss": 0.1, "rate_bps": 1e5,
                                     "deadline_s": 0.5, "value_coding": "uniform", "value_bits": 10,
                                     "dropout": "zero"}, N, "complex", T, seed=3)
    assert ch.signed and ch.link.cfg.loss == 0.1 and ch.link.cfg.seed == 3 and ch.dropout == "zero"
    assert ch.codec == CodecConfig("auto", "uniform", 10, None) and ch.deadline_s == 0.5
    with pytest.raises(ValueError, match="deadline_s"):
        NetworkChannel.from_config({"deadline_s": 7.0}, N, "complex", T, seed=0)


def test_state_link_from_config_loses_states_and_the_controller_keeps_the_last():
    """channel.state_*: the sensor direction has its own lossy link; a lost x[k] leaves the controller
    with the last state received (the accounting counts it)."""
    from cosim.assemble import make_channel
    from cosim.config import resolve
    from cosim.loop import run
    cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 40, "channel.state_loss": 0.3})
    ch = make_channel(cfg)
    seen, sent_x = [], []
    send, collect = ch.sense_send, ch.sense_collect

    def spy_send(k, x, plan_first=None):
        sent_x.append(x.copy())
        return send(k, x, plan_first)

    def spy_collect(k, until):
        got = collect(k, until)
        if got is not None:
            seen.append((sent_x[k], got.x.copy()))
        return got
    ch.sense_send, ch.sense_collect = spy_send, spy_collect
    res = run(cfg, channel=ch)
    assert res.periods == 40
    stale = sum(not np.array_equal(x, got) for x, got in seen)
    lost = ch.state_link.stats.lost
    assert lost > 0 and stale > 0
    # every period whose state frame was lost used an older state (never a made-up one)
    sent = [x for x, _ in seen]
    assert all(any(np.array_equal(got, s) for s in sent[:i + 1]) or not got.any() for i, (_, got) in enumerate(seen))
