"""Sparse codec: control vector theta[k] <-> bit-packed index/value payload.

Index space
    ``basis="real"``: theta in R^N, index j = array position, n = N.
    ``basis="complex"``: theta in C^N, N = 2M+1, entry m = -M..M at array position m+M, conjugate
    symmetric (theta_{-m} = conj(theta_m), theta_0 real). Each conjugate pair is sent once: j = m = 0..M,
    n = M+1; a supported m > 0 carries two values (Re, Im), m = 0 one (Re). Decoding rebuilds the full
    vector. Support = {j : theta_j != 0}, s = |support|; V = number of values (real: s; complex: 2s - [0 in
    support]).

Payload (``EncodedPacket.data``, MSB first, zero-padded to whole bytes) = index code (channel/index_code.py),
then V values:
    fixed        s increasing indices of w = ceil(log2 n) bits             -> s*w bits
    bitmap       bit j set iff j in support                               -> n bits
    enumerative  rank = sum_i C(c_i, i), c_1 < ... < c_s (combinatorial number system)
                                                                          -> ceil(log2 C(n, s)) bits
    float32 / float16: IEEE bit patterns, 32 / 16 bits per value.
    uniform, b bits (2 <= b <= 24), L = 2^(b-1) - 1: scale S = max|v| rounded UP to float32,
        q = round(v/S * L) in [-L, L], sent offset binary (q + L) in b bits; v_hat = q * S / L.
        Worst case |v - v_hat| <= S/(2L) + 4 * 2^-53 * S  (the second term bounds float64 rounding in
        v/S*L and q*S/L; S itself is exact float32, so nothing overflows and |q| <= L).
``data_bits`` = index bits + V * value_bits exactly: these are the bits that ``budget_bits`` limits. The
side information -- n_coeffs, basis, codings, value_bits, s (``n_support``) and the uniform scale S -- is
carried in fixed-size header fields (the SPARSE_CONTROL message, see channel/framing.py) and not counted.

Accuracy: float32 |v - v_hat| <= 2^-24 |v| (normal range; subnormals: <= 2^-150 absolute); float16
|v - v_hat| <= max(2^-11 |v|, 2^-25) (values below half the smallest subnormal 2^-24 become 0; the index is
still sent). Values that do not fit the chosen coding (|v| beyond float32 max, or rounding to inf in
float16) raise ValueError on encode -- never a silent inf.

``auto`` index coding picks the coding with the fewest bits for this packet; ties go to the simpler one
in the order bitmap, fixed, enumerative.

Budget (``budget_bits``): if data_bits would exceed it, whole coefficients (pairs for complex) are dropped,
smallest |theta_j| first (ties: highest array position first); float codings keep the largest s that
fits. For uniform, every (s', b') with b' <= b the largest width that fits is a candidate and the one
minimising the estimated squared error  sum_dropped w_j |theta_j|^2 + sum_kept w_j n_j (S'/L')^2 / 12
wins (w_j = entries of theta represented: 1, or 2 for a complex pair m > 0; n_j values; ties -> larger s').
The packet reports the dropped array positions and the final b; if nothing fits, ValueError.

Plans (packetized predictive control): a 2-D theta of H rows (``encode``), each a vector as above, is sent as
one packet whose index space is the H rows' halves end to end (n_plan = H n, index j = h n + j_h); a complex
row's m = 0 (every j ≡ 0 mod n) carries one value.  ``EncodedPacket.horizon`` = H, ``n_coeffs`` stays the
row's N, and ``decode`` returns the H × N plan.  H = 1 is the one-vector packet above.

Decoding treats the packet as untrusted: any inconsistency raises CodecError naming the field.

This docstring is the layout's specification: tests/c/decode_frames.c decodes packets from it alone (with
mavgen's C headers), and tests/channel/test_c_decoder.py holds it to ``decode``, bit for bit.
"""
from __future__ import annotations

import cmath
import math
import struct
from dataclasses import dataclass

import numpy as np

from channel.bitpack import BitWriter
from channel.index_code import (INDEX_CODINGS, best_index_coding, entropy_bound_bits, index_bits, index_code, index_plan,
                                read_indices)

__all__ = ["BASES", "INDEX_CODINGS", "VALUE_CODINGS", "CodecConfig", "CodecError", "EncodedPacket", "decode",
           "encode", "entropy_bound_bits", "header_error", "index_bits", "index_space"]

BASES = ("real", "complex")                            # wire ids = positions (COSIM_BASIS)
VALUE_CODINGS = ("float32", "float16", "uniform")      # wire ids = positions (COSIM_VALUE_CODING)
_FLOAT_BITS = {"float32": 32, "float16": 16}
MAX_COEFFS = 65535                                     # uint16 n_coeffs on the wire
SYMMETRY_RTOL = 1e-9
UNIFORM_BITS = range(2, 25)


class CodecError(ValueError):
    """Undecodable packet; ``field`` names the offending field, ``reason`` says what was expected."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class CodecConfig:
    index_coding: str = "auto"     # "fixed" | "bitmap" | "enumerative" | "auto"
    value_coding: str = "float32"  # "float32" | "float16" | "uniform"
    value_bits: int = 12           # b for "uniform"
    budget_bits: int | None = None

    def __post_init__(self) -> None:
        if self.index_coding not in INDEX_CODINGS + ("auto",):
            raise ValueError(f"index_coding={self.index_coding!r}: expected one of {INDEX_CODINGS + ('auto',)}")
        if self.value_coding not in VALUE_CODINGS:
            raise ValueError(f"value_coding={self.value_coding!r}: expected one of {VALUE_CODINGS}")
        if self.value_coding == "uniform" and self.value_bits not in UNIFORM_BITS:
            raise ValueError(f"value_bits={self.value_bits!r}: expected an int in 2..24 for uniform")
        if self.budget_bits is not None and not (isinstance(self.budget_bits, int) and self.budget_bits >= 0):
            raise ValueError(f"budget_bits={self.budget_bits!r}: expected None or an int >= 0")


@dataclass(frozen=True, init=False)
class EncodedPacket:
    n_coeffs: int
    basis: str
    index_coding: str        # resolved coding, never "auto"
    value_coding: str
    value_bits: int          # bits per value: 32, 16 or the uniform b actually used
    scale: float             # uniform S (a float32 value); 0.0 otherwise
    n_support: int           # coefficients sent (complex: pairs sent, m in 0..M)
    data: bytes              # packed bits, zero-padded to whole bytes
    data_bits: int           # meaningful bits in data = index bits + values bits
    dropped: tuple[int, ...] = ()  # array positions dropped by the budget (nothing else is ever dropped)
    horizon: int = 1         # rows of a plan (a plan's dropped positions are h·N + position in row h)

    def __init__(self, n_coeffs, basis, index_coding, value_coding, value_bits, scale, n_support, data, data_bits,
                 dropped=(), horizon=1) -> None:
        # the fields at once (the generated __init__ of a frozen dataclass sets them one by one, twice as slow)
        self.__dict__.update(n_coeffs=n_coeffs, basis=basis, index_coding=index_coding, value_coding=value_coding,
                             value_bits=value_bits, scale=scale, n_support=n_support, data=data,
                             data_bits=data_bits, dropped=dropped, horizon=horizon)


def index_space(n_coeffs: int, basis: str) -> int:
    """Size n of the index space: N (real) or M+1 (complex, N = 2M+1)."""
    return n_coeffs if basis == "real" else n_coeffs // 2 + 1


def empty_packet_bits(index_coding: str, n: int) -> int:
    """The payload bits of a packet that carries no value: the least ``budget_bits`` can be (``auto`` can
    always send an empty support in 0 bits)."""
    return 0 if index_coding == "auto" else index_bits(index_coding, n, 0)


# ----------------------------------------------------------------------------------------------- encode

def _half(theta: np.ndarray, basis: str) -> np.ndarray:
    """Validate theta and return the sent half: theta (real) or theta_m for m = 0..M (complex)."""
    if basis not in BASES:
        raise ValueError(f"basis={basis!r}: expected one of {BASES}")
    theta = np.asarray(theta)
    if theta.ndim != 1 or not 1 <= theta.size <= MAX_COEFFS:
        raise ValueError(f"theta: expected a 1-D vector of 1..{MAX_COEFFS} entries, got shape {theta.shape}")
    if not (np.issubdtype(theta.dtype, np.number) or theta.dtype == bool):
        raise ValueError(f"theta: expected a numeric vector, got dtype {theta.dtype}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("theta: non-finite entries")
    if basis == "real":
        if np.iscomplexobj(theta):
            raise ValueError("theta: complex vector given for basis='real'")
        return theta.astype(np.float64)
    if theta.size % 2 == 0:
        raise ValueError(f"theta: basis='complex' needs odd N = 2M+1, got N={theta.size}")
    theta = theta.astype(np.complex128)
    m = theta.size // 2
    tol = SYMMETRY_RTOL * float(np.max(np.abs(theta)))
    asym = np.max(np.abs(theta[:m][::-1] - np.conj(theta[m + 1:]))) if m else 0.0
    if asym > tol or abs(theta[m].imag) > tol:
        raise ValueError(f"theta: not conjugate symmetric (deviation {max(asym, abs(theta[m].imag)):.3g} "
                         f"> {SYMMETRY_RTOL:g} * max|theta|)")
    return theta[m:]


def _values(half: np.ndarray, idx: np.ndarray, per: int | None = None) -> np.ndarray:
    """Values sent for the indices idx (increasing): theta_j, or Re/Im pairs with Im of m=0 omitted (every
    j ≡ 0 mod ``per`` of a plan's rows; one vector: j = 0)."""
    if not np.iscomplexobj(half):
        return half[idx]
    c = half[idx]
    vals = np.column_stack([c.real, c.imag]).ravel()
    if per is None:
        return np.delete(vals, 1) if idx.size and idx[0] == 0 else vals   # drop Im of m=0
    return np.delete(vals, 2 * np.flatnonzero(idx % per == 0) + 1)


def _scale(vals: np.ndarray) -> np.float32:
    """max|v| rounded up to a float32, so that |v| <= S for every value (inf if max|v| > float32 max)."""
    peak = float(np.max(np.abs(vals)))
    with np.errstate(over="ignore"):
        s = np.float32(peak)
        return np.nextafter(s, np.float32(np.inf)) if float(s) < peak else s


def _check_representable(vals: np.ndarray, value_coding: str) -> None:
    """Raise instead of letting a value (or the uniform scale) become inf."""
    if value_coding == "uniform":
        if vals.size and not np.isfinite(_scale(vals)):
            raise ValueError(f"theta: max|v| = {np.max(np.abs(vals))!r} exceeds float32 range of the scale")
        return
    dtype = np.float16 if value_coding == "float16" else np.float32
    with np.errstate(over="ignore"):
        bad = ~np.isfinite(vals.astype(dtype))
    if bad.any():
        raise ValueError(f"theta: value {vals[bad][0]!r} overflows {np.dtype(dtype).name} "
                         f"(value_coding={value_coding!r}); use float32 or uniform")


def encode(theta: np.ndarray, basis: str, cfg: CodecConfig) -> EncodedPacket:
    """Pack theta (see the module docstring for the layout, bounds and budget rule).

    A float64 (real) or complex128 (complex) 1-D array -- what the controller produces -- takes the fast
    path (``_encode_fast``: Python ints, one numpy gather); anything else, and every case the fast path
    declines, takes the general numpy path below, which is also the reference the tests compare against.
    """
    if np.ndim(theta) == 2:
        return _encode_plan(np.asarray(theta), basis, cfg)
    fast = _encode_fast(theta, basis, cfg)
    if fast is not None:
        return fast
    half = _half(theta, basis)
    return _encode_half(half, half.size, int(np.asarray(theta).size), 1, basis, cfg)


def _encode_plan(plan: np.ndarray, basis: str, cfg: CodecConfig) -> EncodedPacket:
    """A plan's rows end to end (module docstring), through the general path."""
    H = plan.shape[0]
    if not 1 <= H <= 255:
        raise ValueError(f"theta: a plan has 1..255 rows, got {H}")
    halves = [_half(row, basis) for row in plan]
    return _encode_half(np.concatenate(halves), halves[0].size, plan.shape[1], H, basis, cfg)


def _encode_half(half: np.ndarray, per: int, n_coeffs: int, horizon: int, basis: str, cfg: CodecConfig
                 ) -> EncodedPacket:
    """Pack the sent half (``per`` indices per row, ``horizon`` rows of N = ``n_coeffs``)."""
    n = half.size
    support = np.flatnonzero(half)
    by = None if horizon == 1 else per
    _check_representable(_values(half, support, by), cfg.value_coding)

    mag = np.abs(half[support])
    keep_order = support[np.lexsort((support, -mag))]   # largest first; equal -> lower position first
    zero_m = keep_order % per == 0                        # m = 0 of a row: one value (complex)
    weight = np.where(zero_m, 1.0, 2.0) if basis == "complex" else np.ones(keep_order.size)
    n_vals = np.where(zero_m, 1, 2) if basis == "complex" else np.ones(keep_order.size, int)
    b_max = cfg.value_bits if cfg.value_coding == "uniform" else _FLOAT_BITS[cfg.value_coding]

    def coding_for(s: int) -> str:
        return best_index_coding(n, s) if cfg.index_coding == "auto" else cfg.index_coding

    s_kept, b = keep_order.size, b_max
    bits = index_bits(coding_for(s_kept), n, s_kept) + int(n_vals.sum()) * b
    if cfg.budget_bits is not None and bits > cfg.budget_bits:
        s_kept, b = _fit_budget(half, keep_order, weight, n_vals, b_max, cfg, coding_for, by)

    idx = np.sort(keep_order[:s_kept])
    coding = coding_for(s_kept)
    vals = _values(half, idx, by)
    w = BitWriter()
    w.write(index_code(coding, n, idx), index_bits(coding, n, idx.size))
    scale = 0.0
    if cfg.value_coding == "uniform":
        if vals.size:
            S = _scale(vals)
            scale = float(S)
            levels = (1 << (b - 1)) - 1
            for q in np.rint(vals / scale * levels).astype(np.int64):
                w.write(int(q) + levels, b)
    else:
        dtype, utype = (np.float32, np.uint32) if cfg.value_coding == "float32" else (np.float16, np.uint16)
        for u in vals.astype(dtype).view(utype):
            w.write(int(u), b)

    dropped = np.sort(keep_order[s_kept:])
    if basis == "complex":
        m = per - 1                                     # M: a row's half holds m = 0..M
        row, j = dropped // per, dropped % per
        dropped = np.unique(np.concatenate([row * n_coeffs + m + j, row * n_coeffs + m - j]))
    return EncodedPacket(n_coeffs=n_coeffs, basis=basis, index_coding=coding,
                         value_coding=cfg.value_coding, value_bits=b, scale=scale, n_support=int(s_kept),
                         data=w.bytes(), data_bits=w.n_bits, dropped=tuple(int(p) for p in dropped), horizon=horizon)


def _fit_budget(half, keep_order, weight, n_vals, b_max, cfg, coding_for, by=None) -> tuple[int, int]:
    """(s', b') under budget_bits per the module docstring's rule; ValueError if nothing fits."""
    n = half.size
    energy = weight * np.abs(half[keep_order]) ** 2
    best, best_err = None, math.inf
    for s in range(keep_order.size, -1, -1):
        idx_bits = index_bits(coding_for(s), n, s)
        v = int(n_vals[:s].sum())
        room = cfg.budget_bits - idx_bits
        if room < 0:
            continue
        if cfg.value_coding != "uniform":
            if v * b_max <= room:
                return s, b_max
            continue
        b = min(b_max, room // v) if v else b_max
        if b < UNIFORM_BITS.start:
            continue
        err = float(energy[s:].sum())
        if v:
            peak = float(np.max(np.abs(_values(half, np.sort(keep_order[:s]), by))))
            step = peak / ((1 << (b - 1)) - 1)
            err += float((weight[:s] * n_vals[:s]).sum()) * step * step / 12
        if err < best_err:
            best, best_err = (s, b), err
    if best is None:
        raise ValueError(f"budget_bits={cfg.budget_bits}: not even an empty packet fits "
                         f"(index_coding={cfg.index_coding!r}, n={n})")
    return best


# ----------------------------------------------------------------------------------------- fast path
_F64, _C128 = np.dtype(np.float64), np.dtype(np.complex128)
_F32, _U32 = struct.Struct(">f"), struct.Struct(">I")     # a float32 and its bit pattern


def _sent_fast(theta, basis: str) -> tuple[int, list[int], list[float]] | None:
    """(n, the support j = 0..n-1 increasing, the values sent) of a float64 (real) or complex128 (complex)
    1-D ndarray, or None for anything the general path must judge: another type or dtype, a size out of
    range, a non-finite entry, an even N or a complex theta that is not exactly conjugate symmetric (the
    general path accepts deviations up to SYMMETRY_RTOL and sends theta_m, m >= 0, as given)."""
    if type(theta) is not np.ndarray or theta.ndim != 1 or not 1 <= theta.size <= MAX_COEFFS:
        return None
    where = theta.nonzero()[0]
    nz, pos = theta[where].tolist(), where.tolist()
    if basis == "real":
        if theta.dtype is not _F64 or not all(map(math.isfinite, nz)):
            return None
        return theta.size, pos, nz
    if basis != "complex" or theta.dtype is not _C128 or not theta.size % 2:
        return None
    m, last, idx, vals = theta.size // 2, len(pos) - 1, [], []
    for i in range(len(pos) // 2, len(pos)):     # the entries m >= 0, each against its mirror -m
        c, j = nz[i], pos[i] - m
        if pos[last - i] != m - j or nz[last - i] != c.conjugate() or not cmath.isfinite(c):
            return None
        idx.append(j)
        vals.append(c.real)
        if j:
            vals.append(c.imag)                   # Im of m = 0 is not sent
    return m + 1, idx, vals


def _encode_fast(theta, basis: str, cfg: CodecConfig) -> EncodedPacket | None:
    """``encode`` without numpy for a theta that ``_sent_fast`` takes, float32 or uniform values, and no
    budget cut; None (the general path decides, and raises) otherwise. Bit-identical to the general
    path: same support, same coding choice, the same IEEE operations per value (v / S * L rounded half to
    even, as np.rint; float32 by the C cast, as astype)."""
    value_coding = cfg.value_coding
    if value_coding == "float16":
        return None
    sent = _sent_fast(theta, basis)
    if sent is None:
        return None
    n, idx, vals = sent
    s = len(idx)
    coding, n_bits = index_plan(cfg.index_coding, n, s)
    b = cfg.value_bits if value_coding == "uniform" else 32
    n_bits += len(vals) * b
    if cfg.budget_bits is not None and n_bits > cfg.budget_bits:
        return None
    acc, scale = index_code(coding, n, idx), 0.0
    if vals and value_coding == "uniform":
        peak = max(map(abs, vals))                # the scale as _scale: max|v| rounded up to a float32
        try:
            raw = _F32.pack(peak)                 # the C cast double -> float, as np.float32(peak)
        except OverflowError:
            return None
        scale = _F32.unpack(raw)[0]
        if scale < peak:                          # the next float32 up: scale >= 0, so its bit pattern + 1
            scale = _F32.unpack(_U32.pack(_U32.unpack(raw)[0] + 1))[0]
            if scale == math.inf:
                return None
        levels = (1 << (b - 1)) - 1
        for v in vals:
            acc = acc << b | (round(v / scale * levels) + levels)
    elif vals:
        try:
            words = struct.pack(f">{len(vals)}f", *vals)
        except OverflowError:                     # a value beyond float32: the general path raises
            return None
        acc = acc << 32 * len(vals) | int.from_bytes(words, "big")
    pad = -n_bits % 8
    return EncodedPacket(theta.size, basis, coding, value_coding, b, scale, s,
                         (acc << pad).to_bytes((n_bits + pad) // 8, "big"), n_bits)


# ----------------------------------------------------------------------------------------------- decode

def header_error(p, n_coeffs: int, basis: str, cfg: CodecConfig, horizon: int = 1) -> CodecError | None:
    """The first header field of packet ``p`` that ``encode(·, basis, cfg)`` of an N = ``n_coeffs`` vector could
    not have produced (a CodecError naming it), or None.

    Checks only the fixed-size header (``p`` may be an EncodedPacket or a framing ControlFragment): N, basis,
    codings, value width (uniform: 2..cfg.value_bits, the budget may lower it), n_support <= n, the exact
    ``data_bits`` = index bits + V values (real V = s; complex V = 2s or 2s - 1) and the budget. Costs
    O(1) (plus one binomial of our own n), so a receiver spends nothing on a packet that cannot be ours.
    ``horizon``: the plan length this receiver takes (a packet announcing another is refused first).
    """
    h = getattr(p, "horizon", 1)
    if h != horizon:
        return CodecError("horizon", f"{h}, this receiver takes plans of H = {horizon}")
    if p.n_coeffs != n_coeffs:
        return CodecError("n_coeffs", f"{p.n_coeffs}, this receiver expects N = {n_coeffs}")
    if p.basis != basis:
        return CodecError("basis", f"{p.basis!r}, this receiver expects {basis!r}")
    if cfg.index_coding != "auto" and p.index_coding != cfg.index_coding:
        return CodecError("index_coding", f"{p.index_coding!r}, this receiver expects {cfg.index_coding!r}")
    if p.value_coding != cfg.value_coding:
        return CodecError("value_coding", f"{p.value_coding!r}, this receiver expects {cfg.value_coding!r}")
    b = p.value_bits
    top = cfg.value_bits if cfg.value_coding == "uniform" else _FLOAT_BITS[cfg.value_coding]
    if not (b == top or (cfg.value_coding == "uniform" and UNIFORM_BITS.start <= b <= top)):
        return CodecError("value_bits", f"{b}, expected {top}" + (" or fewer (>= 2)" if cfg.value_coding == "uniform"
                                                                   else ""))
    n, s = horizon * index_space(n_coeffs, basis), p.n_support
    if not 0 <= s <= n:
        return CodecError("n_support", f"{s} is not in 0..n = {n}")
    idx = index_bits(p.index_coding, n, s)
    # V values of b bits after the index code: real V = s; complex V = 2s − c, c (θ₀'s of the rows sent, whose Im
    # is not sent) in 0..min(s, H) — a range, so the check is arithmetic (b ≥ 2 here)
    low, high = (2 * s - min(s, horizon), 2 * s) if basis == "complex" and s else (s, s)
    v, rest = divmod(p.data_bits - idx, b)
    if rest or not low <= v <= high:
        values = range(high, low - 1, -1)
        return CodecError("data_bits", f"{p.data_bits}, a {p.index_coding} packet of s = {s} needs "
                          + " or ".join(str(idx + v * b) for v in values))
    if cfg.budget_bits is not None and p.data_bits > cfg.budget_bits:
        return CodecError("data_bits", f"{p.data_bits} > the budget of {cfg.budget_bits} bits")
    return None


def decode(packet: EncodedPacket) -> np.ndarray:
    """Rebuild theta_hat (float64 for real, complex128 conjugate-symmetric for complex; a plan: H × N rows);
    CodecError if bad."""
    p = packet
    basis, coding, value_coding, n_coeffs, s, b = (p.basis, p.index_coding, p.value_coding, p.n_coeffs, p.n_support,
                                                   p.value_bits)
    horizon = getattr(p, "horizon", 1)
    if not isinstance(horizon, int) or not 1 <= horizon <= 255:
        raise CodecError("horizon", f"{horizon!r} is not an int in 1..255")
    scale, data, data_bits = p.scale, p.data, p.data_bits
    if basis not in BASES:
        raise CodecError("basis", f"{basis!r} is not one of {BASES}")
    if coding not in INDEX_CODINGS:
        raise CodecError("index_coding", f"{coding!r} is not one of {INDEX_CODINGS}")
    if value_coding not in VALUE_CODINGS:
        raise CodecError("value_coding", f"{value_coding!r} is not one of {VALUE_CODINGS}")
    if not isinstance(n_coeffs, int) or not 1 <= n_coeffs <= MAX_COEFFS:
        raise CodecError("n_coeffs", f"{n_coeffs!r} is not an int in 1..{MAX_COEFFS}")
    real = basis == "real"
    if not real and n_coeffs % 2 == 0:
        raise CodecError("n_coeffs", f"basis complex needs odd N = 2M+1, got {n_coeffs}")
    per = n_coeffs if real else n_coeffs // 2 + 1                   # index_space of a row
    n = horizon * per
    if not isinstance(s, int) or not 0 <= s <= n:
        raise CodecError("n_support", f"{s!r} is not an int in 0..n={n}")
    uniform = value_coding == "uniform"
    if uniform and b not in UNIFORM_BITS:
        raise CodecError("value_bits", f"{b!r} is not in 2..24 for uniform")
    if not uniform and b != _FLOAT_BITS[value_coding]:
        raise CodecError("value_bits", f"{b!r}: {value_coding} needs {_FLOAT_BITS[value_coding]}")
    if not math.isfinite(scale) or scale < 0 or (not uniform and scale != 0):
        raise CodecError("scale", f"{scale!r}: expected a finite S >= 0 for uniform, 0 otherwise")
    if not isinstance(data_bits, int) or data_bits < 0 or len(data) != -(-data_bits // 8):
        raise CodecError("data", f"{len(data)} bytes, data_bits={data_bits!r} needs ceil(data_bits/8)")
    if data_bits % 8 and data[-1] & ((1 << (8 - data_bits % 8)) - 1):
        raise CodecError("data", "padding bits after data_bits are not zero")
    if (s if real else 2 * s - min(s, horizon)) * b > data_bits:
        raise CodecError("data_bits", f"{data_bits} bits cannot hold the values of s={s} coefficients")

    bits = int.from_bytes(data, "big") >> (8 * len(data) - data_bits)     # the data_bits bits, MSB first
    idx, used = read_indices(bits, data_bits, coding, n, s, CodecError)
    n_vals = s if real else 2 * s - (sum(1 for j in idx if j % per == 0) if horizon > 1 else
                                     (1 if idx and idx[0] == 0 else 0))
    if data_bits - used != n_vals * b:
        raise CodecError("data_bits", f"{data_bits} bits given, layout needs {used + n_vals * b}")
    block = bits & ((1 << n_vals * b) - 1)      # the values: exactly the bits after the index code
    if uniform:
        levels, mask, top, vals = (1 << (b - 1)) - 1, (1 << b) - 1, 0, []
        step = scale / levels
        for shift in range((n_vals - 1) * b, -1, -b):    # a loop, not a comprehension: faster for a few
            q = block >> shift & mask
            top = q if q > top else top
            vals.append((q - levels) * step)
        if top > 2 * levels:
            raise CodecError("values", f"quantiser code {top} > 2L = {2 * levels}")
    else:
        vals = struct.unpack(f">{n_vals}{'f' if b == 32 else 'e'}", block.to_bytes(n_vals * b // 8, "big"))
        if not all(map(math.isfinite, vals)):
            raise CodecError("values", "non-finite float value")

    if horizon > 1:
        return _plan_rows(idx, vals, horizon, per, n_coeffs, real)
    if real:
        out = np.zeros(n_coeffs)
        for j, v in zip(idx, vals):
            out[j] = v
        return out
    m = n_coeffs // 2
    out = np.zeros(n_coeffs, dtype=np.complex128)
    it = iter(vals)
    for j in idx:
        re, im = next(it), next(it) if j else 0.0     # Im of m=0 is 0
        # theta_m = re + 1j*im as numpy computes it, signed zeros included: (re + 0j) + (0 + 1j)(im + 0j)
        # = (re + (0*im - 1*0)) + (0 + (0*0 + 1*im))j, and for finite im 0*im - 0 = 0*im, 0 + (0 + im) = im + 0
        c = complex(re + 0.0 * im, im + 0.0)
        out[m + j] = c
        out[m - j] = c.conjugate()                    # m = 0: the conjugate is stored last
    return out


def _plan_rows(idx, vals, horizon: int, per: int, n_coeffs: int, real: bool) -> np.ndarray:
    """The H × N plan of a decoded plan packet's indices and values (each row as ``decode`` builds a vector)."""
    if real:
        out = np.zeros((horizon, n_coeffs))
        for j, v in zip(idx, vals):
            out[j // per, j % per] = v
        return out
    m = n_coeffs // 2
    out = np.zeros((horizon, n_coeffs), dtype=np.complex128)
    it = iter(vals)
    for j in idx:
        row, jj = divmod(j, per)
        re, im = next(it), next(it) if jj else 0.0
        c = complex(re + 0.0 * im, im + 0.0)
        out[row, m + jj] = c
        out[row, m - jj] = c.conjugate()
    return out
