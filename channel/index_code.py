"""Index codes of the sparse codec: the support {c_1 < ... < c_s} of an n-entry index space as one int.

    fixed        the s indices, ceil(log2 n) bits each, increasing           -> s*ceil(log2 n) bits
    bitmap       bit j (MSB first: index 0 is the first bit sent) set iff j in the support -> n bits
    enumerative  rank = sum_i C(c_i, i), i = 1..s (the combinatorial number system, Knuth TAOCP 7.2.1.3)
                                                                             -> ceil(log2 C(n, s)) bits

``index_code`` builds the int, ``read_indices`` reads it back from the packed bits (one int, MSB first)
and checks it as untrusted input; errors are reported through the caller's ``error(field, reason)`` (the
codec passes CodecError). Everything is plain Python ints: for the n of a control vector (tens to a few
hundred) that is faster than numpy, and the rank can be hundreds of bits.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable

INDEX_CODINGS = ("fixed", "bitmap", "enumerative")     # wire ids = positions (COSIM_INDEX_CODING)
AUTO_ORDER = ("bitmap", "fixed", "enumerative")        # tie-break for "auto": simplest first
OVERRUN = "data ends before this field (data_bits too small)"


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


@functools.lru_cache(maxsize=1024)
def best_index_coding(n: int, s: int) -> str:
    """The coding with the fewest bits for s of n indices; ties go to the first of ``AUTO_ORDER``."""
    return min(AUTO_ORDER, key=lambda c: index_bits(c, n, s))  # min() keeps the first of equal keys


@functools.lru_cache(maxsize=1024)
def index_plan(coding: str, n: int, s: int) -> tuple[str, int]:
    """(the coding, its bits) for s of n indices; ``coding="auto"`` resolves to ``best_index_coding``."""
    if coding == "auto":
        coding = best_index_coding(n, s)
    return coding, index_bits(coding, n, s)


def index_code(coding: str, n: int, idx) -> int:
    """The code of the increasing indices ``idx`` as an int of ``index_bits(coding, n, len(idx))`` bits."""
    if coding == "fixed":
        width, acc = (n - 1).bit_length(), 0
        for j in idx:
            acc = acc << width | int(j)
        return acc
    if coding == "bitmap":
        acc = 0
        for j in idx:
            acc |= 1 << (n - 1 - int(j))
        return acc
    rank = 0
    for i, c in enumerate(idx, 1):
        rank += math.comb(int(c), i)
    return rank


def unrank(rank: int, n: int, s: int) -> list[int]:
    """The s indices of enumerative ``rank`` (0 <= rank < C(n, s)), increasing: greedily from i = s down,
    c_i = the largest c below c_{i+1} (below n for i = s) with C(c, i) <= the rank left.

    For i >= 3, c walks down from n - 1 with the binomial updated in place (C(c-1, i) = C(c, i)(c-i)/c,
    C(c-1, i-1) = C(c, i) i/c): O(n + s) big-int steps. The last two are direct: C(c, 2) = c(c-1)/2 <= r
    <=> c <= (1 + sqrt(1 + 8r))/2, and C(c, 1) = c (the paper's packets have s = 2: no walk at all)."""
    idx, c = [], n - 1
    if s >= 3:
        binom = math.comb(c, s)
        for i in range(s, 2, -1):
            while binom > rank:
                binom = binom * (c - i) // c
                c -= 1
            idx.append(c)
            rank -= binom
            binom, c = binom * i // c if c else 0, c - 1
    if s >= 2:
        c2 = min((1 + math.isqrt(1 + 8 * rank)) // 2, c)
        idx.append(c2)
        rank -= c2 * (c2 - 1) // 2
        c = c2 - 1
    if s >= 1:
        idx.append(min(rank, c))
    idx.reverse()
    return idx


def read_indices(bits: int, n_bits: int, coding: str, n: int, s: int,
                 error: Callable[[str, str], Exception]) -> tuple[list[int], int]:
    """(the s indices, the bits their code takes) of the code at the start of ``bits``, an int of ``n_bits``
    bits (MSB first), checked: the code fits in n_bits, fixed indices increase and are < n, a bitmap has s
    bits set, an enumerative rank is < C(n, s); ``raise error(field, reason)`` otherwise."""
    if coding == "fixed":
        width = (n - 1).bit_length()
        used = s * width
        if used > n_bits:
            raise error("indices", OVERRUN)
        mask, rest, idx = (1 << width) - 1, n_bits - used, []
        for i in range(s - 1, -1, -1):                # index i of s ends i widths before the code's end
            idx.append(bits >> (rest + i * width) & mask)
        for a, b in zip(idx, idx[1:]):
            if b <= a:
                raise error("indices", f"fixed indices must increase, got {a} then {b}")
        if idx and idx[-1] >= n:
            raise error("indices", f"index {idx[-1]} out of range 0..{n - 1}")
        return idx, used
    if coding == "bitmap":
        if n > n_bits:
            raise error("indices", OVERRUN)
        mask, idx = bits >> (n_bits - n), []
        while mask:                                   # the set bits, lowest first: bit k is index n-1-k
            low = mask & -mask
            idx.append(n - low.bit_length())
            mask ^= low
        idx.reverse()
        if len(idx) != s:
            raise error("n_support", f"bitmap has {len(idx)} bits set, n_support says {s}")
        return idx, n
    total = math.comb(n, s)
    width = (total - 1).bit_length()                 # index_bits("enumerative", n, s)
    if width > n_bits:
        raise error("indices", OVERRUN)
    rank = bits >> (n_bits - width)
    if rank >= total:
        raise error("indices", f"enumerative rank {rank} >= C({n},{s})")
    return unrank(rank, n, s), width
