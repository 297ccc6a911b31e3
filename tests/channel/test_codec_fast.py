"""The codec's plain-int fast paths are bit-identical to the numpy reference, and as strict.

- ``encode`` of a float64 / complex128 array takes ``_encode_fast``; the same vector as a list takes the
  general numpy path (the reference): packets equal, errors equal, on random and on edge-case vectors.
- ``decode`` builds its values and its vector in Python; ``reference_decode`` below is the numpy
  computation it replaced (same formulas, same casts) and the results are compared bit for bit (signed
  zeros included) on valid packets with arbitrary bit patterns.
- ``unrank`` (enumerative indices) against the greedy definition, exhaustively for small n.
- Every CodecError of ``decode`` and every FrameError of ``FrameCodec.parse`` keeps its exact text.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from channel import codec
from channel.codec import CodecConfig, CodecError, EncodedPacket, decode, encode
from channel.dialect import cosim_ncs as mav
from channel.framing import ControlFragment, FrameCodec, FrameError, ParsedFrame
from channel.index_code import index_bits, index_code, unrank

from tests.channel.test_codec import vectors

CONFIGS = [CodecConfig(ic, vc, b) for ic in ("auto", "fixed", "bitmap", "enumerative")
           for vc, b in (("float32", 12), ("uniform", 2), ("uniform", 12), ("uniform", 24), ("float16", 12))]


def outcome(fn):
    try:
        return fn()
    except ValueError as e:
        return (type(e), str(e))


def same_as_reference(theta: np.ndarray, basis: str, cfg: CodecConfig) -> None:
    fast = outcome(lambda: encode(theta, basis, cfg))
    ref = outcome(lambda: encode(list(theta), basis, cfg))       # a list: the general numpy path
    assert fast == ref, (theta, basis, cfg)


@settings(max_examples=300, deadline=None)
@given(vec=vectors(limit=1e6), cfg=st.sampled_from(CONFIGS), budget=st.one_of(st.none(), st.integers(0, 600)))
def test_fast_encode_is_the_reference_encode(vec, cfg, budget):
    theta, basis = vec
    cfg = dataclasses.replace(cfg, budget_bits=budget)
    same_as_reference(theta, basis, cfg)
    if budget is None and cfg.value_coding != "float16":
        assert codec._encode_fast(theta, basis, cfg) is not None       # the fast path was taken


EDGE = [0.0, -0.0, 5e-324, 1e-300, 1.401298464324817e-45, 1.1754943508222875e-38, 0.5, 1.5, 2.5, -2.5,
        16.636615753173828, 3.4028234663852886e38, 3.4028235677973366e38, 3.40282357e38, 3.5e38, 1e300,
        65504.0, 65519.99, 65520.0, 1e-8]


def test_fast_encode_edge_values():
    """Rounding ties, float32 limits (round-up of the scale to and past FLT_MAX), subnormals, signed zeros,
    non-finite entries, near-symmetric complex vectors (the reference path's tolerance) and odd types."""
    rnd = random.Random(0)
    vecs = []
    for _ in range(400):
        n = rnd.choice((1, 2, 5, 51))
        real = np.zeros(n)
        for j in rnd.sample(range(n), rnd.randint(0, n)):
            real[j] = rnd.choice(EDGE) * rnd.choice((1, -1))
        vecs.append((real, "real"))
        m = rnd.choice((0, 1, 3, 25))
        cplx = np.zeros(2 * m + 1, complex)
        for j in rnd.sample(range(m + 1), rnd.randint(0, m + 1)):
            c = complex(rnd.choice(EDGE) * rnd.choice((1, -1)), 0.0 if j == 0 else rnd.choice(EDGE))
            cplx[m + j], cplx[m - j] = c, c.conjugate()
        if rnd.random() < 0.2:
            cplx[rnd.randrange(cplx.size)] *= 1 + 1e-12             # asymmetric within (or beyond) the tolerance
        if rnd.random() < 0.1:
            cplx[m] = complex(cplx[m].real, -0.0)                    # theta_0 = a - 0j
        vecs.append((cplx, "complex"))
    vecs += [(np.array([np.nan, 1.0]), "real"), (np.array([np.inf]), "real"), (np.array([0, np.inf, 0], complex), "complex"),
             (np.array([1 + 1j, 2.0, 1 - 1j]), "complex"), (np.zeros(4, complex), "complex"), (np.array([1j]), "real"),
             (np.zeros((2, 2)), "real"), (np.zeros(0), "real"), (np.array([1.0, 2.0]), "polar")]
    for theta, basis in vecs:
        for cfg in CONFIGS:
            same_as_reference(theta, basis, cfg)
    assert encode(np.array([1.0, 2.0], np.float32), "real", CodecConfig()) == encode([1.0, 2.0], "real", CodecConfig())


def test_paper_theta_takes_the_fast_path():
    theta = np.zeros(101, complex)
    for j, c in ((5, 6.2 - 12.0j), (10, -2.4 - 16.6j)):
        theta[50 + j], theta[50 - j] = c, c.conjugate()
    for cfg in (CodecConfig(value_coding="uniform"), CodecConfig()):
        assert codec._encode_fast(theta, "complex", cfg) == encode(list(theta), "complex", cfg)


# ------------------------------------------------------------------------------------------------- decode

def reference_decode(p: EncodedPacket) -> np.ndarray:
    """The numpy computation of the values and of theta_hat that ``decode`` did before the fast path."""
    n = codec.index_space(p.n_coeffs, p.basis)
    bits = int.from_bytes(p.data, "big") >> (8 * len(p.data) - p.data_bits)
    w = index_bits(p.index_coding, n, p.n_support)
    code = bits >> (p.data_bits - w)
    s, width = p.n_support, (n - 1).bit_length()
    if p.index_coding == "fixed":
        idx = [code >> (width * (s - 1 - i)) & ((1 << width) - 1) for i in range(s)]
    elif p.index_coding == "bitmap":
        idx = [j for j in range(n) if code >> (n - 1 - j) & 1]
    else:
        idx = unrank_reference(code, n, s)
    n_vals = p.n_support if p.basis == "real" else 2 * p.n_support - (1 if idx and idx[0] == 0 else 0)
    b = p.value_bits
    raw = np.array([bits >> (p.data_bits - w - b * (i + 1)) & ((1 << b) - 1) for i in range(n_vals)], dtype=np.int64)
    if p.value_coding == "uniform":
        levels = (1 << (b - 1)) - 1
        vals = (raw - levels) * (p.scale / levels)
    else:
        dtype, utype = (np.float32, np.uint32) if b == 32 else (np.float16, np.uint16)
        vals = raw.astype(utype).view(dtype).astype(np.float64)
    idx_arr = np.asarray(idx, dtype=np.int64)
    if p.basis == "real":
        out = np.zeros(p.n_coeffs)
        out[idx_arr] = vals
        return out
    m = p.n_coeffs // 2
    re_im = np.insert(vals, 1, 0.0) if idx and idx[0] == 0 else vals
    c = re_im[0::2] + 1j * re_im[1::2]
    out = np.zeros(p.n_coeffs, dtype=np.complex128)
    out[m + idx_arr] = c
    out[m - idx_arr] = np.conj(c)
    return out


def unrank_reference(rank: int, n: int, s: int) -> list[int]:
    """Greedy inverse of rank = sum C(c_i, i): c_i = the largest c < c_{i+1} with C(c, i) <= the rank left."""
    idx, hi = [], n
    for i in range(s, 0, -1):
        c = hi - 1
        while math.comb(c, i) > rank:
            c -= 1
        idx.append(c)
        rank -= math.comb(c, i)
        hi = c
    return idx[::-1]


def bits_of(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).view(np.uint64).tobytes()


SPECIAL32 = (0, 0x80000000, 1, 0x80000001, 0x00800000, 0x3F800000, 0xBF800000, 0x7F7FFFFF)
SPECIAL16 = (0, 0x8000, 1, 0x8001, 0x0400, 0x3C00, 0x7BFF, 0xFBFF)


def test_decode_is_bit_identical_to_the_numpy_reference():
    rnd = random.Random(1)
    for _ in range(4000):
        basis = rnd.choice(("real", "complex"))
        n_coeffs = rnd.choice((1, 3, 23, 51, 101, 255))
        n = codec.index_space(n_coeffs, basis)
        s = rnd.randint(0, min(n, 10))
        idx = sorted(rnd.sample(range(n), s))
        coding = rnd.choice(codec.INDEX_CODINGS)
        value_coding, b = rnd.choice((("float32", 32), ("float16", 16), ("uniform", rnd.randint(2, 24))))
        n_vals = s if basis == "real" else 2 * s - (1 if idx and idx[0] == 0 else 0)
        acc, width = index_code(coding, n, idx), index_bits(coding, n, s)
        for _ in range(n_vals):
            if value_coding == "uniform":
                top = 2 * ((1 << (b - 1)) - 1)                     # codes 0..2L: q = -L..L
                v = rnd.choice((0, top // 2, top, rnd.randint(0, top)))
            else:
                special = SPECIAL32 if b == 32 else SPECIAL16
                v = rnd.choice(special) if rnd.random() < 0.4 else rnd.randrange(1 << b)
                exponent = (v >> 23) & 0xFF if b == 32 else (v >> 10) & 0x1F
                if exponent == (0xFF if b == 32 else 0x1F):
                    v ^= 1 << (30 if b == 32 else 14)                # keep it finite
            acc, width = acc << b | v, width + b
        pad = -width % 8
        scale = rnd.choice((0.0, -0.0, 1e-45, 1.0, 16.636615753173828)) if value_coding == "uniform" else 0.0
        p = EncodedPacket(n_coeffs, basis, coding, value_coding, b, scale, s,
                          (acc << pad).to_bytes((width + pad) // 8, "big"), width)
        out = decode(p)
        ref = reference_decode(p)
        assert out.dtype == ref.dtype and out.shape == ref.shape and bits_of(out) == bits_of(ref), p


def test_unrank_inverts_the_rank():
    for n in range(1, 13):
        for s in range(n + 1):
            for support in itertools.combinations(range(n), s):
                assert unrank(index_code("enumerative", n, support), n, s) == list(support)
    rnd = random.Random(2)
    for _ in range(500):
        n = rnd.choice((51, 101, 255, 2000))
        s = rnd.randint(0, min(n, 40))
        rank = rnd.randrange(math.comb(n, s))
        assert unrank(rank, n, s) == unrank_reference(rank, n, s)


# -------------------------------------------------------------------------------- errors keep their text

def pkt(**kw) -> EncodedPacket:
    theta = np.zeros(101)
    theta[[3, 10, 50]] = [1.5, -2.0, 0.25]
    return dataclasses.replace(encode(theta, "real", CodecConfig("fixed")), **kw)


def bits(p: EncodedPacket, fields) -> EncodedPacket:
    acc, n = 0, 0
    for v, w in fields:
        acc, n = (acc << w) | v, n + w
    pad = -n % 8
    return dataclasses.replace(p, data=(acc << pad).to_bytes((n + pad) // 8, "big"), data_bits=n)


DECODE_ERRORS = [
    (lambda: pkt(basis="polar"), "basis", "'polar' is not one of ('real', 'complex')"),
    (lambda: pkt(index_coding="huffman"), "index_coding",
     "'huffman' is not one of ('fixed', 'bitmap', 'enumerative')"),
    (lambda: pkt(value_coding="float8"), "value_coding", "'float8' is not one of ('float32', 'float16', 'uniform')"),
    (lambda: pkt(n_coeffs=0), "n_coeffs", "0 is not an int in 1..65535"),
    (lambda: pkt(n_coeffs=100, basis="complex"), "n_coeffs", "basis complex needs odd N = 2M+1, got 100"),
    (lambda: pkt(n_support=102), "n_support", "102 is not an int in 0..n=101"),
    (lambda: pkt(value_coding="uniform", value_bits=25), "value_bits", "25 is not in 2..24 for uniform"),
    (lambda: pkt(value_bits=16), "value_bits", "16: float32 needs 32"),
    (lambda: pkt(scale=1.0), "scale", "1.0: expected a finite S >= 0 for uniform, 0 otherwise"),
    (lambda: pkt(data=pkt().data + b"\0"), "data", "16 bytes, data_bits=117 needs ceil(data_bits/8)"),
    (lambda: pkt(data=pkt().data[:-1] + bytes([pkt().data[-1] | 1])), "data",
     "padding bits after data_bits are not zero"),
    (lambda: pkt(n_support=4), "data_bits", "117 bits cannot hold the values of s=4 coefficients"),
    (lambda: pkt(n_support=2), "data_bits", "117 bits given, layout needs 78"),
    (lambda: bits(pkt(n_support=2), [(10, 7), (3, 7), (0, 64)]), "indices", "fixed indices must increase, got 10 then 3"),
    (lambda: bits(pkt(n_support=1), [(120, 7), (0, 32)]), "indices", "index 120 out of range 0..100"),
    (lambda: bits(pkt(value_coding="uniform", value_bits=2, scale=1.0, n_support=9), [(0, 20)]), "indices",
     "data ends before this field (data_bits too small)"),
    (lambda: bits(pkt(index_coding="bitmap", n_support=1), [(0, 101), (0, 32)]), "n_support",
     "bitmap has 0 bits set, n_support says 1"),
    (lambda: bits(pkt(index_coding="bitmap", n_support=2), [(0, 64)]), "indices",
     "data ends before this field (data_bits too small)"),
    (lambda: bits(pkt(index_coding="enumerative", n_support=1), [(101, 7), (0, 32)]), "indices",
     "enumerative rank 101 >= C(101,1)"),
    (lambda: bits(pkt(n_support=1), [(3, 7), (0x7FC00000, 32)]), "values", "non-finite float value"),
    (lambda: bits(pkt(value_coding="uniform", value_bits=4, scale=1.0, n_support=1), [(3, 7), (15, 4)]), "values",
     "quantiser code 15 > 2L = 14"),
]


@pytest.mark.parametrize("make, field, reason", DECODE_ERRORS)
def test_decode_errors_keep_field_and_text(make, field, reason):
    with pytest.raises(CodecError) as err:
        decode(make())
    assert (err.value.field, err.value.reason) == (field, reason)


def recrc(frame: bytearray) -> bytes:
    cls = mav.mavlink_map.get(int.from_bytes(frame[7:10], "little"))
    end = 10 + frame[1]
    crc = mav.x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([cls.crc_extra if cls else 0]))
    frame[end:end + 2] = crc.crc.to_bytes(2, "little")
    return bytes(frame)


def control(**fields) -> bytes:
    """A SPARSE_CONTROL frame built by pymavlink with the given fields (CRC valid)."""
    f = dict(k=1, n_coeffs=101, basis=0, index_coding=0, value_coding=0, value_bits=32, n_support=1, scale=0.0,
             data_bits=39, frag_index=0, frag_count=1, data=b"\x06" + bytes(234))
    f.update(fields)
    m = mav.MAVLink(None)
    return bytes(m.sparse_control_encode(**f).pack(m))


def patched(frame: bytes, at: int, value: bytes) -> bytes:
    f = bytearray(frame)
    f[at:at + len(value)] = value
    return recrc(f)


def grown(frame: bytes, extra: bytes) -> bytes:
    """The frame with ``extra`` payload bytes appended (len adjusted, CRC fixed): a non-truncating sender."""
    f = bytearray(frame)
    end = 10 + f[1]
    f[end:end] = extra
    f[1] += len(extra)
    return recrc(f)


STATE = FrameCodec().state_frame(1, [1.0, 2.0])
PARSE_ERRORS = [
    (b"\xfd" * 5, "length", "header", "5 bytes < 12"),
    (b"\xfe" + control()[1:], "bad_field", "magic", "0xfe, expected 0xfd"),
    (patched(control(), 2, b"\x04"), "bad_field", "incompat_flags", "unknown bits 0x04"),
    (control()[:-1], "length", "len", "datagram 32 bytes, header says 33"),
    (patched(control(), 7, b"\x01\x00\x00"), "unknown_message", "msgid", "1"),
    (control()[:-2] + b"\0\0", "crc", "checksum", ""),
    (control(frag_count=2), "bad_field", "frag_count", "2, data_bits=39 needs 1"),
    (control(data_bits=2000, frag_count=2, frag_index=2), "bad_field", "frag_index", "2 >= frag_count 2"),
    (control(data=b"\x06\x00\x00\x00\x00\x01" + bytes(229)), "bad_field", "data", "nonzero bytes after the 5-byte chunk"),
    (grown(control(data=bytes(235), frag_count=1, data_bits=7), b"\0\0\1"), "bad_field", "data",
     "nonzero bytes after the 1-byte chunk"),
    (control(scale=float("inf")), "bad_field", "scale", "not finite"),
    (control(basis=2, index_coding=3), "bad_field", "basis", "id 2 not in 0..1"),
    (control(index_coding=3, value_coding=3), "bad_field", "index_coding", "id 3 not in 0..2"),
    (control(value_coding=3), "bad_field", "value_coding", "id 3 not in 0..2"),
    (patched(STATE, 10 + 132, b"\x11"), "bad_field", "n_states", "17 > 16"),
    (patched(STATE, 10 + 16, b"\x01"), "bad_field", "x", "non-finite entry or nonzero entry past n_states"),
    (grown(STATE + b"", bytes(138 - STATE[1])), "length", "payload", "138 > 137 bytes"),   # x, k, n, plan_first
]


@pytest.mark.parametrize("datagram, reason, field, detail", PARSE_ERRORS)
def test_parse_errors_keep_reason_field_and_text(datagram, reason, field, detail):
    with pytest.raises(FrameError) as err:
        FrameCodec().parse(datagram)
    assert (err.value.reason.value, err.value.field, err.value.detail) == (reason, field, detail)


def test_non_truncated_and_truncated_payloads_parse_alike():
    """Zero bytes a sender did not truncate, and a payload truncated inside the fixed fields, read as zeros."""
    short = FrameCodec().parse(grown(control(), bytes(40)))
    assert short.fragment == FrameCodec().parse(control()).fragment
    zero = control(k=0, n_coeffs=0, n_support=0, value_bits=0, data_bits=0, frag_count=1, data=bytes(235))
    assert zero[1] == 20                                   # truncated after frag_count, the last nonzero byte
    f = FrameCodec().parse(zero).fragment
    assert (f.n_coeffs, f.data_bits, f.chunk) == (0, 0, b"")


def test_frozen_records_keep_their_fields():
    """EncodedPacket, ControlFragment and ParsedFrame have hand-written __init__s (one dict update, faster than
    the generated one): same parameters, order and defaults as their fields; still frozen."""
    import inspect
    for cls in (EncodedPacket, ControlFragment, ParsedFrame):
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        fields = dataclasses.fields(cls)
        assert [p.name for p in params] == [f.name for f in fields]
        assert [p.default for p in params] == [inspect.Parameter.empty if f.default is dataclasses.MISSING
                                               else f.default for f in fields]
    p = pkt()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.scale = 1.0
    assert dataclasses.replace(p, scale=2.0).scale == 2.0 and hash(p) == hash(dataclasses.replace(p))
