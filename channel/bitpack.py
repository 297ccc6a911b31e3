"""MSB-first bit writer for the sparse codec (``codec.decode`` reads the same layout back from one int).

Bits are appended most-significant first: writing ``(v, w)`` puts bit ``w-1`` of ``v`` first. ``bytes()``
pads the stream with zero bits to a whole number of bytes, i.e. ``len(data) == ceil(n_bits / 8)``.
The stream is one Python int, so fields of any width (the enumerative rank can be
hundreds of bits) need no special casing.
"""
from __future__ import annotations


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
