"""Sparse codec: control vector theta[k] <-> bit-packed index/value payload.

Index space
    ``basis="real"``: theta in R^N, index j = array position, n = N.
    ``basis="complex"``: theta in C^N, N = 2M+1, entry m = -M..M at array position m+M, conjugate
    symmetric (theta_{-m} = conj(theta_m), theta_0 real). Each conjugate pair is sent once: j = m = 0..M,
    n = M+1; a supported m > 0 carries two values (Re, Im), m = 0 one (Re). Decoding rebuilds the full
    vector. Support = {j : theta_j != 0}, s = |support|; V = number of values (real: s; complex: 2s - [0 in
    support]).

Payload (``EncodedPacket.data``, MSB first, zero-padded to whole bytes) = index code, then V values:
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

Decoding treats the packet as untrusted: any inconsistency raises CodecError naming the field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from channel.bitpack import BitReader, BitWriter

BASES = ("real", "complex")                            # wire ids = positions (COSIM_BASIS)
INDEX_CODINGS = ("fixed", "bitmap", "enumerative")     # wire ids = positions (COSIM_INDEX_CODING)
VALUE_CODINGS = ("float32", "float16", "uniform")      # wire ids = positions (COSIM_VALUE_CODING)
_AUTO_ORDER = ("bitmap", "fixed", "enumerative")       # tie-break for "auto": simplest first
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


@dataclass(frozen=True)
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


def index_space(n_coeffs: int, basis: str) -> int:
    """Size n of the index space: N (real) or M+1 (complex, N = 2M+1)."""
    return n_coeffs if basis == "real" else n_coeffs // 2 + 1


def index_bits(coding: str, n: int, s: int) -> int:
    """Bits of the index code: fixed s*ceil(log2 n), bitmap n, enumerative ceil(log2 C(n, s))."""
    if coding == "fixed":
        return s * (n - 1).bit_length()
    if coding == "bitmap":
        return n
    return (math.comb(n, s) - 1).bit_length()


def entropy_bound_bits(n: int, s: int, value_bits: int) -> int:
    """ceil(log2 C(n, s)) + s*b: bits to name an s-subset of n indices plus s values of b bits."""
    return (math.comb(n, s) - 1).bit_length() + s * value_bits


def _best_index_coding(n: int, s: int) -> str:
    return min(_AUTO_ORDER, key=lambda c: index_bits(c, n, s))  # min() keeps the first of equal keys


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


def _values(half: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Values sent for the indices idx (increasing): theta_j, or Re/Im pairs with Im of m=0 omitted."""
    if not np.iscomplexobj(half):
        return half[idx]
    c = half[idx]
    vals = np.column_stack([c.real, c.imag]).ravel()
    return np.delete(vals, 1) if idx.size and idx[0] == 0 else vals   # drop Im of m=0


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
    """Pack theta (see the module docstring for the layout, bounds and budget rule)."""
    half = _half(theta, basis)
    n = half.size
    support = np.flatnonzero(half)
    _check_representable(_values(half, support), cfg.value_coding)

    mag = np.abs(half[support])
    keep_order = support[np.lexsort((support, -mag))]   # largest first; equal -> lower position first
    weight = np.where(keep_order == 0, 1.0, 2.0) if basis == "complex" else np.ones(keep_order.size)
    n_vals = np.where(keep_order == 0, 1, 2) if basis == "complex" else np.ones(keep_order.size, int)
    b_max = cfg.value_bits if cfg.value_coding == "uniform" else _FLOAT_BITS[cfg.value_coding]

    def coding_for(s: int) -> str:
        return _best_index_coding(n, s) if cfg.index_coding == "auto" else cfg.index_coding

    s_kept, b = keep_order.size, b_max
    bits = index_bits(coding_for(s_kept), n, s_kept) + int(n_vals.sum()) * b
    if cfg.budget_bits is not None and bits > cfg.budget_bits:
        s_kept, b = _fit_budget(half, keep_order, weight, n_vals, b_max, cfg, coding_for)

    idx = np.sort(keep_order[:s_kept])
    coding = coding_for(s_kept)
    vals = _values(half, idx)
    w = BitWriter()
    _write_indices(w, coding, n, idx)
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
        m = half.size - 1                               # M: half holds m = 0..M
        dropped = np.unique(np.concatenate([m + dropped, m - dropped]))
    return EncodedPacket(n_coeffs=int(np.asarray(theta).size), basis=basis, index_coding=coding,
                         value_coding=cfg.value_coding, value_bits=b, scale=scale, n_support=int(s_kept),
                         data=w.bytes(), data_bits=w.n_bits, dropped=tuple(int(p) for p in dropped))


def _fit_budget(half, keep_order, weight, n_vals, b_max, cfg, coding_for) -> tuple[int, int]:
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
            peak = float(np.max(np.abs(_values(half, np.sort(keep_order[:s])))))
            step = peak / ((1 << (b - 1)) - 1)
            err += float((weight[:s] * n_vals[:s]).sum()) * step * step / 12
        if err < best_err:
            best, best_err = (s, b), err
    if best is None:
        raise ValueError(f"budget_bits={cfg.budget_bits}: not even an empty packet fits "
                         f"(index_coding={cfg.index_coding!r}, n={n})")
    return best


def _write_indices(w: BitWriter, coding: str, n: int, idx: np.ndarray) -> None:
    if coding == "fixed":
        width = (n - 1).bit_length()
        for j in idx:
            w.write(int(j), width)
    elif coding == "bitmap":
        mask = 0
        for j in idx:
            mask |= 1 << (n - 1 - int(j))     # MSB first: bit for index 0 is sent first
        w.write(mask, n)
    else:
        rank = sum(math.comb(int(c), i + 1) for i, c in enumerate(idx))
        w.write(rank, index_bits("enumerative", n, idx.size))


# ----------------------------------------------------------------------------------------------- decode

def _overrun(field: str) -> None:
    raise CodecError(field, "data ends before this field (data_bits too small)")


def _read_indices(r: BitReader, coding: str, n: int, s: int) -> list[int]:
    if coding == "fixed":
        width = (n - 1).bit_length()
        idx = [r.read(width, "indices") for _ in range(s)]
        for a, b in zip(idx, idx[1:]):
            if b <= a:
                raise CodecError("indices", f"fixed indices must increase, got {a} then {b}")
        if idx and idx[-1] >= n:
            raise CodecError("indices", f"index {idx[-1]} out of range 0..{n - 1}")
        return idx
    if coding == "bitmap":
        mask = r.read(n, "indices")
        idx = [j for j in range(n) if mask >> (n - 1 - j) & 1]
        if len(idx) != s:
            raise CodecError("n_support", f"bitmap has {len(idx)} bits set, n_support says {s}")
        return idx
    rank = r.read(index_bits("enumerative", n, s), "indices")
    if rank >= math.comb(n, s):
        raise CodecError("indices", f"enumerative rank {rank} >= C({n},{s})")
    # Greedy inverse of rank = sum C(c_i, i): c_i = largest c with C(c, i) <= remaining rank. The binomial
    # is updated incrementally (C(c-1,i) = C(c,i)(c-i)/c, C(c-1,i-1) = C(c,i) i/c): O(n + s) big-int steps.
    idx, c = [], n - 1
    binom = math.comb(c, s) if s else 0
    for i in range(s, 0, -1):
        while binom > rank:
            binom = binom * (c - i) // c
            c -= 1
        idx.append(c)
        rank -= binom
        if i > 1:
            binom, c = binom * i // c if c else 0, c - 1
    return idx[::-1]


def header_error(p, n_coeffs: int, basis: str, cfg: CodecConfig) -> CodecError | None:
    """The first header field of packet ``p`` that ``encode(·, basis, cfg)`` of an N = ``n_coeffs`` vector could
    not have produced (a CodecError naming it), or None.

    Checks only the fixed-size header (``p`` may be an EncodedPacket or a framing ControlFragment): N, basis,
    codings, value width (uniform: 2..cfg.value_bits, the budget may lower it), n_support <= n, the exact
    ``data_bits`` = index bits + V values (real V = s; complex V = 2s or 2s - 1) and the budget. Costs
    O(1) (plus one binomial of our own n), so a receiver spends nothing on a packet that cannot be ours.
    """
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
    n, s = index_space(n_coeffs, basis), p.n_support
    if not 0 <= s <= n:
        return CodecError("n_support", f"{s} is not in 0..n = {n}")
    idx = index_bits(p.index_coding, n, s)
    values = (2 * s, 2 * s - 1) if basis == "complex" and s else (s,)
    if p.data_bits not in {idx + v * b for v in values}:
        return CodecError("data_bits", f"{p.data_bits}, a {p.index_coding} packet of s = {s} needs "
                          + " or ".join(str(idx + v * b) for v in values))
    if cfg.budget_bits is not None and p.data_bits > cfg.budget_bits:
        return CodecError("data_bits", f"{p.data_bits} > the budget of {cfg.budget_bits} bits")
    return None


def decode(packet: EncodedPacket) -> np.ndarray:
    """Rebuild theta_hat (float64 for real, complex128 conjugate-symmetric for complex); CodecError if bad."""
    p = packet
    if p.basis not in BASES:
        raise CodecError("basis", f"{p.basis!r} is not one of {BASES}")
    if p.index_coding not in INDEX_CODINGS:
        raise CodecError("index_coding", f"{p.index_coding!r} is not one of {INDEX_CODINGS}")
    if p.value_coding not in VALUE_CODINGS:
        raise CodecError("value_coding", f"{p.value_coding!r} is not one of {VALUE_CODINGS}")
    if not isinstance(p.n_coeffs, int) or not 1 <= p.n_coeffs <= MAX_COEFFS:
        raise CodecError("n_coeffs", f"{p.n_coeffs!r} is not an int in 1..{MAX_COEFFS}")
    if p.basis == "complex" and p.n_coeffs % 2 == 0:
        raise CodecError("n_coeffs", f"basis complex needs odd N = 2M+1, got {p.n_coeffs}")
    n = index_space(p.n_coeffs, p.basis)
    if not isinstance(p.n_support, int) or not 0 <= p.n_support <= n:
        raise CodecError("n_support", f"{p.n_support!r} is not an int in 0..n={n}")
    s = p.n_support
    uniform = p.value_coding == "uniform"
    b = p.value_bits
    if uniform and b not in UNIFORM_BITS:
        raise CodecError("value_bits", f"{b!r} is not in 2..24 for uniform")
    if not uniform and b != _FLOAT_BITS[p.value_coding]:
        raise CodecError("value_bits", f"{b!r}: {p.value_coding} needs {_FLOAT_BITS[p.value_coding]}")
    if not math.isfinite(p.scale) or p.scale < 0 or (not uniform and p.scale != 0):
        raise CodecError("scale", f"{p.scale!r}: expected a finite S >= 0 for uniform, 0 otherwise")
    if not isinstance(p.data_bits, int) or p.data_bits < 0 or len(p.data) != -(-p.data_bits // 8):
        raise CodecError("data", f"{len(p.data)} bytes, data_bits={p.data_bits!r} needs ceil(data_bits/8)")
    if p.data_bits % 8 and p.data[-1] & ((1 << (8 - p.data_bits % 8)) - 1):
        raise CodecError("data", "padding bits after data_bits are not zero")
    if (2 * s - 1 if p.basis == "complex" else s) * b > p.data_bits:
        raise CodecError("data_bits", f"{p.data_bits} bits cannot hold the values of s={s} coefficients")

    r = BitReader(p.data, p.data_bits, _overrun)
    idx = _read_indices(r, p.index_coding, n, s)
    n_vals = 2 * s - (1 if idx and idx[0] == 0 else 0) if p.basis == "complex" else s
    if r.remaining != n_vals * b:
        raise CodecError("data_bits", f"{p.data_bits} bits given, layout needs {r.pos + n_vals * b}")
    raw = np.array([r.read(b, "values") for _ in range(n_vals)], dtype=np.int64)
    if uniform:
        levels = (1 << (b - 1)) - 1
        if raw.size and raw.max() > 2 * levels:
            raise CodecError("values", f"quantiser code {int(raw.max())} > 2L = {2 * levels}")
        vals = (raw - levels) * (p.scale / levels)
    else:
        dtype, utype = (np.float32, np.uint32) if b == 32 else (np.float16, np.uint16)
        with np.errstate(invalid="ignore"):           # signalling-NaN patterns warn on the cast
            vals = raw.astype(utype).view(dtype).astype(np.float64)
        if not np.all(np.isfinite(vals)):
            raise CodecError("values", "non-finite float value")

    idx_arr = np.asarray(idx, dtype=np.int64)
    if p.basis == "real":
        out = np.zeros(p.n_coeffs)
        out[idx_arr] = vals
        return out
    m = p.n_coeffs // 2
    re_im = np.insert(vals, 1, 0.0) if idx and idx[0] == 0 else vals  # Im of m=0 is 0
    c = re_im[0::2] + 1j * re_im[1::2]
    out = np.zeros(p.n_coeffs, dtype=np.complex128)
    out[m + idx_arr] = c
    out[m - idx_arr] = np.conj(c)
    return out
