"""MAVLink 2 packet format with ``struct``: header, payload truncation, X.25 CRC with CRC_EXTRA, signature.

What pymavlink's generated ``MAVLink_message._pack`` / ``sign_packet`` build (pymavlink 2.4.50, wire
protocol 2.0), byte for byte, without its per-message objects; tests/channel/test_wire.py compares the two
on every message we send. References: https://mavlink.io/en/guide/serialization.html (packet format,
payload truncation), https://mavlink.io/en/guide/crc.html (X.25 CRC, CRC_EXTRA),
https://mavlink.io/en/guide/message_signing.html (signature).

Packet (MAVLink 2)::

    0    magic 0xFD           1  len (payload bytes on the wire)   2  incompat_flags (0x01 = signed)
    3    compat_flags         4  seq     5  sysid     6  compid     7..9  msgid (24 bit, little endian)
    10   payload: the message fields sorted by type size (pymavlink's ``unpacker`` order), trailing zero
         bytes removed but at least one byte kept (the receiver reads missing bytes as zero)
    +len checksum (uint16 LE) = CRC-16/MCRF4XX (the X.25 CRC of the spec: reflected polynomial 0x8408,
         init 0xFFFF, no final xor) over bytes 1..9+len followed by the message's CRC_EXTRA byte
    [+2  signature, 13 bytes, when incompat_flags & 0x01: link_id (uint8), timestamp (uint48 LE, 10 us
         units since 2015-01-01 UTC), then the first 6 bytes of SHA-256(secret_key + every packet byte
         before them, i.e. header + payload + checksum + link_id + timestamp)]

The CRC runs at C speed through ``binascii.crc_hqx``, the MSB-first CRC-16 with polynomial 0x1021: a
reflected CRC equals the non-reflected one computed on bit-reversed bytes, with the register bit-reversed
at the end (0x8408 is 0x1021 reversed and the init value 0xFFFF is its own reverse).
"""
from __future__ import annotations

import binascii
import hashlib
import struct

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
HEADER_LEN = 10
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13                      # link_id 1 + timestamp 6 + signature 6

HEADER = struct.Struct("<BBBBBBBHB")    # magic, len, incompat, compat, seq, sysid, compid, msgid lo16, hi8
_LINK_TS = struct.Struct("<BQ")         # link_id, timestamp: pymavlink packs 8 bytes and keeps the first 7
_REVERSED = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))   # byte -> its bits in reverse order
_REVERSED_BYTE = tuple(_REVERSED[i:i + 1] for i in range(256))     # crc_extra -> its reversed byte


def crc16(data: bytes, crc_extra: int) -> bytes:
    """Checksum field (2 bytes, little endian) of ``data`` = packet bytes 1..9+len, with ``crc_extra``.

    CRC-16/MCRF4XX as pymavlink's ``x25crc``: ``x25crc(data)``, then ``accumulate(bytes([crc_extra]))``.
    """
    r = binascii.crc_hqx(_REVERSED_BYTE[crc_extra], binascii.crc_hqx(data.translate(_REVERSED), 0xFFFF))
    # reflect the 16-bit register: little-endian bytes of reflect16(r) = reversed bytes of r, big endian
    return r.to_bytes(2, "big").translate(_REVERSED)


def crc16_int(data: bytes, crc_extra: int) -> int:
    """The same checksum as an int (pymavlink's ``x25crc(...).crc``)."""
    return int.from_bytes(crc16(data, crc_extra), "little")


def truncate(payload: bytes) -> bytes:
    """MAVLink 2 payload truncation: drop trailing zero bytes, keep at least the first byte."""
    return payload.rstrip(b"\0") or payload[:1]


def signature(secret_key: bytes, signed_part: bytes) -> bytes:
    """The 6 signature bytes: SHA-256(secret_key + signed_part)[:6] (``signed_part`` = packet up to them)."""
    return hashlib.sha256(secret_key + signed_part).digest()[:6]


def build(msgid: int, crc_extra: int, payload: bytes, seq: int, system_id: int, component_id: int,
          signing: tuple[bytes, int, int] | None = None) -> bytes:
    """One MAVLink 2 packet of the full (untruncated) ``payload``; ``signing`` = (secret_key, link_id,
    timestamp) signs it. Raises ``struct.error`` for out-of-range header fields, as pymavlink does."""
    body = payload.rstrip(b"\0") or payload[:1]    # truncate(payload)
    head = HEADER.pack(MAGIC_V2, len(body), IFLAG_SIGNED if signing else 0, 0, seq, system_id, component_id,
                       msgid & 0xFFFF, msgid >> 16)
    packet = head + body
    r = binascii.crc_hqx(_REVERSED_BYTE[crc_extra], binascii.crc_hqx(packet[1:].translate(_REVERSED), 0xFFFF))
    packet += r.to_bytes(2, "big").translate(_REVERSED)      # crc16(packet[1:], crc_extra), inlined
    if signing:
        key, link_id, timestamp = signing
        packet += _LINK_TS.pack(link_id, timestamp)[:7]
        packet += signature(key, packet)
    return packet
