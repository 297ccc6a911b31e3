"""Sparse codec: round trips, size formulas, error bounds, budget mode, CodecError on bad packets."""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from channel.codec import (CodecConfig, CodecError, EncodedPacket, decode, encode, entropy_bound_bits,
                           index_bits)

INDEX = ("fixed", "bitmap", "enumerative")
VALUES = ("float32", "float16", "uniform")
EPS64 = 2.0 ** -53


def ceil_log2(x: int) -> int:
    """Smallest k with 2^k >= x, computed independently of the codec (x >= 1)."""
    k = 0
    while (1 << k) < x:
        k += 1
    return k


def expected_index_bits(coding: str, n: int, s: int) -> int:
    return {"fixed": s * ceil_log2(n), "bitmap": n, "enumerative": ceil_log2(math.comb(n, s))}[coding]


def half_of(theta: np.ndarray, basis: str) -> np.ndarray:
    return theta if basis == "real" else theta[theta.size // 2:]


def n_values(half: np.ndarray, basis: str) -> int:
    s = np.count_nonzero(half)
    return s if basis == "real" else 2 * s - (half[0] != 0)


def sent_values(half: np.ndarray, basis: str) -> np.ndarray:
    idx = np.flatnonzero(half)
    if basis == "real":
        return half[idx]
    return np.concatenate([[half[j].real, half[j].imag] if j else [half[j].real] for j in idx]) if idx.size else np.zeros(0)


@st.composite
def vectors(draw, basis=None, limit=1e4):
    """(theta, basis): any length 1..255 (odd for complex), any support, finite nonzero values."""
    basis = basis or draw(st.sampled_from(["real", "complex"]))
    value = st.floats(-limit, limit, allow_nan=False, allow_infinity=False).filter(lambda v: v != 0)
    if basis == "real":
        n = draw(st.integers(1, 255))
        support = draw(st.sets(st.integers(0, n - 1)))
        theta = np.zeros(n)
        for j in support:
            theta[j] = draw(value)
        return theta, basis
    m_max = draw(st.integers(0, 127))
    theta = np.zeros(2 * m_max + 1, dtype=complex)
    for m in draw(st.sets(st.integers(0, m_max))):
        re = draw(value) if m == 0 else draw(st.one_of(st.just(0.0), value))
        im = 0.0 if m == 0 else draw(value) if re == 0 else draw(st.one_of(st.just(0.0), value))
        c = complex(re, im)
        theta[m_max + m], theta[m_max - m] = c, c.conjugate()
    return theta, basis


def assert_within_bound(theta: np.ndarray, out: np.ndarray, pkt: EncodedPacket) -> None:
    """Per real component: the error bound stated in channel/codec.py for the packet's value coding."""
    err = np.abs(np.concatenate([(out - theta).real, (out - theta).imag]))
    mag = np.abs(np.concatenate([theta.real, theta.imag]))
    if pkt.value_coding == "float32":
        bound = np.where(mag >= 2.0 ** -126, mag * 2.0 ** -24, 2.0 ** -150)
    elif pkt.value_coding == "float16":
        bound = np.maximum(mag * 2.0 ** -11, 2.0 ** -25)
    else:
        levels = 2 ** (pkt.value_bits - 1) - 1
        bound = np.full(mag.shape, pkt.scale / (2 * levels) + 4 * EPS64 * pkt.scale)
    assert np.all(err <= bound), (err - bound).max()


@settings(max_examples=300, deadline=None)
@given(vec=vectors(), index_coding=st.sampled_from(INDEX + ("auto",)), value_coding=st.sampled_from(VALUES),
       b=st.integers(2, 24))
def test_round_trip_sizes_and_bounds(vec, index_coding, value_coding, b):
    theta, basis = vec
    pkt = encode(theta, basis, CodecConfig(index_coding, value_coding, b))
    out = decode(pkt)
    half = half_of(theta, basis)
    n, s = half.size, np.count_nonzero(half)

    assert out.shape == theta.shape and out.dtype == (np.float64 if basis == "real" else np.complex128)
    assert pkt.n_support == s and pkt.dropped == ()
    assert set(np.flatnonzero(out)) <= set(np.flatnonzero(theta))      # zeros stay exactly zero
    assert_within_bound(theta, out, pkt)
    if basis == "complex":
        m = theta.size // 2
        assert np.array_equal(out[:m][::-1], np.conj(out[m + 1:])) and out[m].imag == 0

    per_value = {"float32": 32, "float16": 16, "uniform": b}[value_coding]
    sizes = {c: expected_index_bits(c, n, s) for c in INDEX}
    chosen = pkt.index_coding
    if index_coding == "auto":
        assert sizes[chosen] == min(sizes.values())
        assert chosen == next(c for c in ("bitmap", "fixed", "enumerative") if sizes[c] == min(sizes.values()))
    else:
        assert chosen == index_coding
    assert pkt.value_bits == per_value
    assert pkt.data_bits == sizes[chosen] + n_values(half, basis) * per_value
    assert len(pkt.data) == math.ceil(pkt.data_bits / 8)
    if value_coding == "uniform":
        vals = sent_values(half, basis)
        assert pkt.scale == (float(np.float32(pkt.scale)) if s else 0.0)
        assert s == 0 or pkt.scale >= np.max(np.abs(vals))               # rounded up: nothing overflows


@settings(max_examples=200, deadline=None)
@given(vec=vectors(), index_coding=st.sampled_from(INDEX + ("auto",)), value_coding=st.sampled_from(VALUES),
       b=st.integers(2, 24), frac=st.floats(0, 1))
def test_budget_fits_and_drops_smallest(vec, index_coding, value_coding, b, frac):
    theta, basis = vec
    full = encode(theta, basis, CodecConfig(index_coding, value_coding, b))
    budget = int(frac * full.data_bits)
    half = half_of(theta, basis)
    n, m = half.size, (theta.size // 2 if basis == "complex" else 0)
    try:
        pkt = encode(theta, basis, CodecConfig(index_coding, value_coding, b, budget_bits=budget))
    except ValueError as e:   # only when not even s = 0 fits: a bitmap always costs n bits
        assert "budget_bits" in str(e) and index_coding == "bitmap" and n > budget
        return
    assert pkt.data_bits <= budget
    out = decode(pkt)
    dropped_j = sorted({p - m for p in pkt.dropped if p >= m})
    kept_j = sorted(set(np.flatnonzero(half)) - set(dropped_j))
    assert pkt.n_support == len(kept_j)
    if basis == "complex":            # pairs are dropped together
        assert set(pkt.dropped) == {m + j for j in dropped_j} | {m - j for j in dropped_j}
    if pkt.dropped:
        assert full.data_bits > budget
        assert all(theta[p] != 0 and out[p] == 0 for p in pkt.dropped)
        if kept_j:
            assert np.max(np.abs(half[dropped_j])) <= np.min(np.abs(half[kept_j]))
    if value_coding == "uniform":
        assert 2 <= pkt.value_bits <= b
    else:
        assert pkt.value_bits == full.value_bits
        if dropped_j:                 # float codings keep the largest s that fits: one more would not
            s1 = pkt.n_support + 1
            nxt = dropped_j[int(np.argmax(np.abs(half[dropped_j])))]
            v1 = s1 if basis == "real" else 2 * s1 - (0 in kept_j + [nxt])
            codings = INDEX if index_coding == "auto" else (index_coding,)
            assert min(expected_index_bits(c, n, s1) for c in codings) + v1 * pkt.value_bits > budget
    kept_theta = theta.copy()
    kept_theta[list(pkt.dropped)] = 0
    assert_within_bound(kept_theta, out, pkt)


def test_budget_uniform_lowers_b_before_dropping_when_cheaper():
    theta = np.zeros(101)
    theta[[5, 40, 90]] = [1.0, -0.9, 0.8]
    full = encode(theta, "real", CodecConfig("fixed", "uniform", 12))
    assert full.data_bits == 3 * 7 + 3 * 12
    pkt = encode(theta, "real", CodecConfig("fixed", "uniform", 12, budget_bits=3 * 7 + 3 * 8))
    assert (pkt.n_support, pkt.value_bits, pkt.dropped) == (3, 8, ())
    assert pkt.data_bits <= 45


def test_budget_reports_dropped_positions_and_b():
    theta = np.zeros(101)
    theta[[3, 10, 50, 77, 100]] = [1.5, -2, 0.25, 1e-3, 7]
    pkt = encode(theta, "real", CodecConfig("auto", "float32", budget_bits=3 * 32 + 20))
    assert pkt.dropped == (50, 77) and pkt.n_support == 3 and pkt.data_bits <= 116
    assert np.array_equal(decode(pkt)[[3, 10, 100]], [1.5, -2, 7])
    with pytest.raises(ValueError, match="budget_bits"):
        encode(theta, "real", CodecConfig("bitmap", "float32", budget_bits=100))


def test_empty_and_full_vectors():
    for n in (1, 2, 101):
        for coding in INDEX:
            z = encode(np.zeros(n), "real", CodecConfig(coding))
            assert z.n_support == 0 and z.data_bits == (n if coding == "bitmap" else 0)
            assert np.array_equal(decode(z), np.zeros(n))
            full = np.arange(1, n + 1, dtype=float)
            assert np.array_equal(decode(encode(full, "real", CodecConfig(coding))), full)


def test_enumerative_rank_is_a_bijection():
    for n in range(1, 9):
        for s in range(n + 1):
            seen = set()
            for support in itertools.combinations(range(n), s):
                theta = np.zeros(n)
                theta[list(support)] = 1.0
                pkt = encode(theta, "real", CodecConfig("enumerative", "float16"))
                rank = int.from_bytes(pkt.data, "big") >> (8 * len(pkt.data) - pkt.data_bits + 16 * s)
                seen.add(rank)
                assert np.array_equal(decode(pkt), theta)
            assert seen == set(range(math.comb(n, s)))


def test_entropy_bound_bits():
    assert entropy_bound_bits(101, 8, 12) == ceil_log2(math.comb(101, 8)) + 96 == 38 + 96
    assert entropy_bound_bits(5, 0, 12) == 0 and entropy_bound_bits(5, 5, 3) == 15
    assert index_bits("enumerative", 101, 8) == 38


def test_encode_rejects_bad_input():
    with pytest.raises(ValueError, match="conjugate"):
        encode(np.array([1 + 1j, 2.0, 1 + 1j]), "complex", CodecConfig())
    with pytest.raises(ValueError, match="conjugate"):
        encode(np.array([0, 1j, 0]), "complex", CodecConfig())
    encode(np.array([1 - 1j, 2.0, 1 + 1j * (1 + 1e-12)]), "complex", CodecConfig())  # within 1e-9 relative
    with pytest.raises(ValueError, match="odd"):
        encode(np.zeros(4, complex), "complex", CodecConfig())
    with pytest.raises(ValueError, match="float16"):
        encode(np.array([0.0, 70000.0]), "real", CodecConfig(value_coding="float16"))
    with pytest.raises(ValueError, match="float16"):
        encode(np.array([65520.0]), "real", CodecConfig(value_coding="float16"))     # rounds to inf
    with pytest.raises(ValueError, match="float32"):
        encode(np.array([1e39]), "real", CodecConfig(value_coding="float32"))
    with pytest.raises(ValueError, match="float32"):
        encode(np.array([1e39]), "real", CodecConfig(value_coding="uniform"))
    with pytest.raises(ValueError, match="non-finite"):
        encode(np.array([np.nan]), "real", CodecConfig())
    with pytest.raises(ValueError, match="complex vector"):
        encode(np.array([1j]), "real", CodecConfig())
    with pytest.raises(ValueError, match="value_bits"):
        CodecConfig(value_coding="uniform", value_bits=25)
    with pytest.raises(ValueError, match="index_coding"):
        CodecConfig(index_coding="huffman")


def test_uniform_bound_is_tight_at_the_worst_case():
    b, levels = 4, 7
    theta = np.array([7.0, 0.5])        # 0.5 = half a step (S/L = 1): the worst case of round()
    pkt = encode(theta, "real", CodecConfig("bitmap", "uniform", b))
    assert pkt.scale == 7.0
    assert abs(decode(pkt)[1] - 0.5) == pytest.approx(pkt.scale / (2 * levels))


def packet(coding: str = "fixed", **kw) -> EncodedPacket:
    """A valid packet (3 nonzeros in R^101, float32) with fields overridden by kw."""
    theta = np.zeros(101)
    theta[[3, 10, 50]] = [1.5, -2.0, 0.25]
    return dataclasses.replace(encode(theta, "real", CodecConfig(coding)), **kw)


def with_bits(pkt: EncodedPacket, fields: list[tuple[int, int]]) -> EncodedPacket:
    acc, n = 0, 0
    for v, w in fields:
        acc, n = (acc << w) | v, n + w
    pad = -n % 8
    return dataclasses.replace(pkt, data=(acc << pad).to_bytes((n + pad) // 8, "big"), data_bits=n)


@pytest.mark.parametrize("make, field", [
    (lambda: packet(basis="polar"), "basis"),
    (lambda: packet(index_coding="huffman"), "index_coding"),
    (lambda: packet(value_coding="float8"), "value_coding"),
    (lambda: packet(n_coeffs=0), "n_coeffs"),
    (lambda: packet(n_coeffs=100, basis="complex"), "n_coeffs"),
    (lambda: packet(n_support=102), "n_support"),
    (lambda: packet(value_bits=16), "value_bits"),
    (lambda: packet(scale=1.0), "scale"),
    (lambda: packet(value_coding="uniform", value_bits=25), "value_bits"),
    (lambda: packet(scale=float("nan"), value_coding="uniform", value_bits=12), "scale"),
    (lambda: packet(data=packet().data + b"\0"), "data"),
    (lambda: packet(data=packet().data[:-1]), "data"),
    (lambda: packet(data_bits=packet().data_bits - 1), "data_bits"),
    (lambda: packet(n_support=4), "data_bits"),
    (lambda: packet(n_support=2), "data_bits"),
    (lambda: with_bits(packet(n_support=2), [(10, 7), (3, 7), (0, 64)]), "indices"),        # not increasing
    (lambda: with_bits(packet(n_support=1), [(120, 7), (0, 32)]), "indices"),               # out of range
    (lambda: with_bits(packet(n_support=1), [(3, 7), (0x7FC00000, 32)]), "values"),         # NaN
    (lambda: with_bits(packet(n_support=1), [(3, 7), (0x7F800000, 32)]), "values"),         # inf
    (lambda: with_bits(packet("bitmap", n_support=1), [(0, 101), (0, 32)]), "n_support"),
    (lambda: with_bits(packet("enumerative", n_support=1), [(101, 7), (0, 32)]), "indices"),
    (lambda: with_bits(packet(value_coding="uniform", value_bits=4, scale=1.0, n_support=1),
                       [(3, 7), (15, 4)]), "values"),                                       # code > 2L
    (lambda: dataclasses.replace(packet(), data=packet().data[:-1] + bytes([packet().data[-1] | 1])), "data"),
])
def test_decode_rejects_inconsistent_packets(make, field):
    with pytest.raises(CodecError) as err:
        decode(make())
    assert err.value.field == field and field in str(err.value)
