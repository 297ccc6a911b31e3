"""The checks of the ``channel.*`` configuration keys (their defaults and meanings: ``cosim.network.keys``),
the one codec builder, the signing key file, and who speaks on the wire (MAVLink system/component ids)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from channel.codec import CodecConfig
from channel.framing import CONTROLLER_ID, SENSOR_ID  # noqa: F401  (who speaks on the wire; re-exported)

from ..model.delay import PRE_ARRIVAL_RULES
from .keys import CHANNEL_KEYS

DROPOUT_POLICIES = PRE_ARRIVAL_RULES          # what the actuator plays until θ̂[k] arrives
SIGNING_T0 = 1           # first signing timestamp: deterministic, +1 per frame (FrameCodec)


def bad_value(key: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"channel.{key} = {value!r}: must be {allowed}")


def _is_none(value: Any) -> bool:
    return value is None or value == "" or (isinstance(value, str) and value.lower() == "none")


def _num(key: str, value: Any, allowed: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise bad_value(key, value, allowed)
    return float(value)


def _int(key: str, value: Any, allowed: str) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise bad_value(key, value, allowed)
    return value


def codec_config(values: dict[str, Any]) -> CodecConfig:
    """The codec of the flat ``channel.*`` values (index_coding, value_coding, value_bits, budget_bits): the one
    place a CodecConfig is built from a configuration, so the sender and every receiver agree."""
    try:
        return CodecConfig(values["index_coding"], values["value_coding"], values["value_bits"],
                           values["budget_bits"])
    except ValueError as err:
        raise ValueError(f"channel.{err}") from None


#: the largest key file: 64 hex digits and a little whitespace (a larger file is not a key: /dev/zero, a log)
MAX_KEY_FILE_BYTES = 128
#: the largest passphrase file, and the shortest passphrase
MAX_PASSPHRASE_BYTES, MIN_PASSPHRASE_CHARS = 4096, 8


def read_secret_file(path: str | Path, key: str, limit: int, expected: str = "a secret") -> bytes:
    """The bytes of a secret file, refused as ssh refuses a private key: not a regular file (a FIFO would block,
    a device never end), readable or writable by group or others, or larger than ``limit``.  Opened
    non-blocking and read once, bounded: nothing here can hang or exhaust memory."""
    import os
    import stat
    p = str(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as err:
        raise ValueError(f"channel.{key} = {p!r}: cannot open it ({err.strerror}); expected a file of "
                         f"{expected}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"channel.{key} = {p!r}: not a regular file (a FIFO, a device or a directory); a secret "
                             "must be a file of its own")
        if st.st_mode & 0o077:
            raise ValueError(f"channel.{key} = {p!r}: readable or writable by group or others (mode "
                             f"{stat.S_IMODE(st.st_mode):03o}); a secret must be private: chmod 600 {p}")
        if st.st_size > limit:
            raise ValueError(f"channel.{key} = {p!r}: {st.st_size} bytes, more than a secret of this kind "
                             f"({limit} at most)")
        return os.read(fd, limit + 1)[:limit + 1]
    finally:
        os.close(fd)


def load_signing_key(path: str | Path) -> bytes:
    """32-byte key from a private regular file holding 32 raw bytes or 64 hex digits (surrounding whitespace
    allowed; ``read_secret_file``'s checks).  Refused: an all-zero key, and 32 bytes that are printable text
    ending in a newline — a passphrase, which ``channel.signing_passphrase_file`` takes."""
    p = str(path)
    expected = "32 raw bytes or 64 hexadecimal characters"
    raw = read_secret_file(p, "signing_key_file", MAX_KEY_FILE_BYTES, expected)
    key = None
    if len(raw) == 32:
        if raw.endswith(b"\n") and all(32 <= c < 127 or c in b"\t\r\n" for c in raw):
            raise ValueError(f"channel.signing_key_file = {p!r}: 32 bytes of printable text ending in a newline "
                             "look like a passphrase, not a random key: give the file as channel.signing_passphrase_file "
                             "(its SHA-256 becomes the key), or write a key: head -c 32 /dev/urandom > key")
        key = raw
    else:
        text = raw.strip()
        if len(text) == 64:
            try:
                key = bytes.fromhex(text.decode("ascii"))
            except (UnicodeDecodeError, ValueError):
                pass
    if key is None:
        raise ValueError(f"channel.signing_key_file = {p!r}: holds {len(raw)} bytes that are not a key; "
                         f"expected {expected}")
    if not any(key):
        raise ValueError(f"channel.signing_key_file = {p!r}: an all-zero key (MAVLink's 'signing disabled'); "
                         "write a random one: head -c 32 /dev/urandom > key && chmod 600 key")
    return key


def load_signing_passphrase(path: str | Path) -> bytes:
    """The key of a passphrase file: SHA-256 of the passphrase (UTF-8, one trailing newline dropped), the
    derivation MAVProxy's ``signing setup PASSPHRASE`` uses, so a link set up there verifies here."""
    import hashlib
    p = str(path)
    raw = read_secret_file(p, "signing_passphrase_file", MAX_PASSPHRASE_BYTES, "a passphrase")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"channel.signing_passphrase_file = {p!r}: not UTF-8 text") from None
    text = text[:-1] if text.endswith("\n") else text
    text = text[:-1] if text.endswith("\r") else text
    if len(text) < MIN_PASSPHRASE_CHARS:
        raise ValueError(f"channel.signing_passphrase_file = {p!r}: a passphrase of {len(text)} characters; at least "
                         f"{MIN_PASSPHRASE_CHARS} are needed")
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_secret(values: dict[str, Any], prefix: str = "") -> bytes | None:
    """The run's signing key from the channel keys (``prefix`` "channel." for a flat config): the key file's,
    the passphrase file's, or None (unsigned); both given is an error."""
    key_file, phrase_file = values.get(prefix + "signing_key_file"), values.get(prefix + "signing_passphrase_file")
    if key_file and phrase_file:
        raise ValueError("channel.signing_key_file and channel.signing_passphrase_file are both set: give one")
    if key_file:
        return load_signing_key(key_file)
    if phrase_file:
        return load_signing_passphrase(phrase_file)
    return None


def check_channel_key(key: str, value: Any) -> Any:
    """Validate one channel key (flat name) and return its normalised value; ValueError names key, value
    and what is allowed. "none"/"" mean None for the optional keys (TOML has no null)."""
    if key not in CHANNEL_KEYS:
        raise ValueError(f"unknown channel key {key!r}; keys: {', '.join(CHANNEL_KEYS)}")
    if key == "enabled":
        if not isinstance(value, bool):
            raise bad_value(key, value, "true or false")
        return value
    if key in ("rate_bps", "state_rate_bps", "budget_bits", "queue_bytes", "burst", "deadline_s",
               "state_deadline_s") and _is_none(value):
        return None
    if key in ("rate_bps", "state_rate_bps"):
        v = _num(key, value, "a number > 0 (bit/s) or none")
        if v <= 0:
            raise bad_value(key, value, "a number > 0 (bit/s) or none")
        return v
    if key in ("delay_s", "jitter_s", "reorder_delay_s", "deadline_s", "state_delay_s", "state_deadline_s"):
        v = _num(key, value, "a finite number of seconds ≥ 0")
        if v < 0:
            raise bad_value(key, value, "a finite number of seconds ≥ 0")
        return v
    if key in ("loss", "loss_bad", "duplicate", "reorder", "corrupt", "state_loss"):
        v = _num(key, value, "a probability in [0, 1]")
        if not 0.0 <= v <= 1.0:
            raise bad_value(key, value, "a probability in [0, 1]")
        return v
    if key == "burst":
        allowed = "none or [p_good_to_bad, p_bad_to_good], both in [0, 1]"
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise bad_value(key, value, allowed)
        ps = tuple(_num(key, p, allowed) for p in value)
        if not all(0.0 <= p <= 1.0 for p in ps):
            raise bad_value(key, value, allowed)
        return ps
    if key in ("queue_bytes", "budget_bits"):
        allowed = "an integer ≥ 0 or none"
        v = _int(key, value, allowed)
        if v < 0:
            raise bad_value(key, value, allowed)
        return v
    if key == "index_coding":
        options = ("auto", "fixed", "bitmap", "enumerative")
        if value not in options:
            raise bad_value(key, value, "one of " + ", ".join(options))
        return value
    if key == "value_coding":
        options = ("float32", "float16", "uniform")
        if value not in options:
            raise bad_value(key, value, "one of " + ", ".join(options))
        return value
    if key == "value_bits":
        v = _int(key, value, "an integer in [2, 24]")
        if not 2 <= v <= 24:
            raise bad_value(key, value, "an integer in [2, 24]")
        return v
    if key in ("signing_key_file", "signing_passphrase_file"):
        if not isinstance(value, str):
            raise bad_value(key, value, "a file path (string), or empty for unsigned frames")
        if value:
            (load_signing_key if key == "signing_key_file" else load_signing_passphrase)(value)
        return value
    if key == "dropout":
        if value not in DROPOUT_POLICIES:
            raise bad_value(key, value, "one of " + ", ".join(DROPOUT_POLICIES))
        return value
    if key == "trigger":
        if value not in ("periodic", "event"):
            raise bad_value(key, value, "periodic or event")
        return value
    if key == "trigger_threshold":
        v = _num(key, value, "a finite number ≥ 0")
        if v < 0:
            raise bad_value(key, value, "a finite number ≥ 0")
        return v
    raise AssertionError(key)  # every key is handled above


def worst_fragments(n_coeffs: int, basis: str, codec, horizon: int = 1) -> int:
    """The most MAVLink fragments one packet of this codec can take (any support size; the budget caps the
    bits): 1 means every packet fits one frame, so unsigned reassembly has nothing to be poisoned with."""
    from channel.codec import index_bits, index_space
    from channel.framing import CHUNK_BYTES, PLAN_CHUNK_BYTES, frag_count_for
    from channel.index_code import INDEX_CODINGS
    per = index_space(n_coeffs, basis)
    n = per * horizon
    b = {"float32": 32, "float16": 16}.get(codec.value_coding, codec.value_bits)
    codings = INDEX_CODINGS if codec.index_coding == "auto" else (codec.index_coding,)
    worst = 0
    for s in range(n + 1):
        values = s if basis == "real" else 2 * s - min(s, horizon)
        bits = min(index_bits(c, n, s) for c in codings) + values * b
        if codec.budget_bits is not None:
            bits = min(bits, codec.budget_bits)
        worst = max(worst, bits)
    return frag_count_for(worst, CHUNK_BYTES if horizon == 1 else PLAN_CHUNK_BYTES)
