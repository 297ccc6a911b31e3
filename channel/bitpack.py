"""MSB-first bit writer and reader for the sparse codec.

Bits are appended most-significant first: writing ``(v, w)`` puts bit ``w-1`` of ``v`` first. ``bytes()``
pads the stream with zero bits to a whole number of bytes, i.e. ``len(data) == ceil(n_bits / 8)``.
Both sides keep the stream as one Python int, so fields of any width (the enumerative rank can be
hundreds of bits) need no special casing.
"""
from __future__ import annotations

from typing import Callable


class BitWriter:
    """Append unsigned fields of a given width."""

    def __init__(self) -> None:
        self._acc = 0
        self.n_bits = 0

    def write(self, value: int, width: int) -> None:
        if width < 0 or value < 0 or value >> width:
            raise ValueError(f"value {value} does not fit in {width} bits")
        self._acc = (self._acc << width) | value
        self.n_bits += width

    def bytes(self) -> bytes:
        pad = -self.n_bits % 8
        return (self._acc << pad).to_bytes((self.n_bits + pad) // 8, "big")


class BitReader:
    """Read unsigned fields from the first ``n_bits`` bits of ``data``.

    Reading past ``n_bits`` calls ``overrun(field)``, which must raise: the caller decides the error type
    (the codec raises CodecError naming the field).
    """

    def __init__(self, data: bytes, n_bits: int, overrun: Callable[[str], None]) -> None:
        if n_bits > 8 * len(data):
            overrun("data")
        self._acc = int.from_bytes(data, "big") >> (8 * len(data) - n_bits)
        self.n_bits = n_bits
        self.pos = 0
        self._overrun = overrun

    def read(self, width: int, field: str) -> int:
        end = self.pos + width
        if end > self.n_bits:
            self._overrun(field)
        value = (self._acc >> (self.n_bits - end)) & ((1 << width) - 1)
        self.pos = end
        return value

    @property
    def remaining(self) -> int:
        return self.n_bits - self.pos
