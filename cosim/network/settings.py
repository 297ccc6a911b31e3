"""The ``channel.*`` configuration keys (flat names here; ``cosim.config`` prefixes them), their checks,
the signing key file, and who speaks on the wire (MAVLink system/component ids)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from channel.codec import CodecConfig
from channel.framing import CONTROLLER_ID, SENSOR_ID  # noqa: F401  (who speaks on the wire; re-exported)

from ..model.delay import PRE_ARRIVAL_RULES

DROPOUT_POLICIES = PRE_ARRIVAL_RULES          # what the actuator plays until θ̂[k] arrives
SIGNING_T0 = 1           # first signing timestamp: deterministic, +1 per frame (FrameCodec)

CHANNEL_KEYS: dict[str, Any] = {
    "enabled": False, "rate_bps": None, "delay_s": 0.0, "jitter_s": 0.0, "loss": 0.0, "burst": None,
    "loss_bad": 1.0, "duplicate": 0.0, "reorder": 0.0, "reorder_delay_s": 0.0, "corrupt": 0.0,
    "queue_bytes": None, "index_coding": "auto", "value_coding": "float32", "value_bits": 12,
    "budget_bits": None, "signing_key_file": "", "dropout": "hold", "deadline_s": None,
    "state_rate_bps": None, "state_delay_s": 0.0, "state_loss": 0.0, "state_deadline_s": None,
    "trigger": "periodic", "trigger_threshold": 0.1,
}

CHANNEL_HELP: dict[str, str] = {
    "enabled": "send θ[k] over the simulated network (false = the paper's ideal channel)",
    "rate_bps": "bottleneck rate in bit/s, counting frame + 28 IP/UDP bytes; none = infinitely fast",
    "delay_s": "propagation delay in seconds",
    "jitter_s": "extra delay ~ Uniform[0, jitter_s) seconds (never reorders by itself)",
    "loss": "loss probability per datagram (in the good state when burst is set)",
    "burst": "Gilbert-Elliott burst loss [p_good_to_bad, p_bad_to_good]; none = independent loss",
    "loss_bad": "loss probability in the bad state of the burst model",
    "duplicate": "probability a datagram is delivered twice (the copy is never applied twice)",
    "reorder": "probability a datagram is held back by reorder_delay_s",
    "reorder_delay_s": "how long a reordered datagram is held back, in seconds",
    "corrupt": "probability per datagram of one flipped bit (caught by the CRC, counted as rejected)",
    "queue_bytes": "bytes that may wait behind the datagram in service; none = unbounded queue",
    "index_coding": "support coding: auto, fixed, bitmap or enumerative",
    "value_coding": "value coding: float32, float16 or uniform",
    "value_bits": "bits per value b for uniform value coding (2..24)",
    "budget_bits": "payload bit budget per period (smallest coefficients dropped); none = unlimited",
    "signing_key_file": "MAVLink 2 signing key file (32 raw bytes or 64 hex chars); empty = unsigned",
    "dropout": "what the actuator plays until θ̂[k] has arrived (all period if it never does): hold (the last "
               "command's waveform goes on), last_value (its last u held) or zero",
    "deadline_s": "θ̂[k] acts from its arrival (the knot at or after it) if all its frames arrived by kT + "
                  "deadline_s (0..T); none = T, the end of the period",
    "trigger": "periodic (send θ[k] or the plan every period) or event (send only when what the plant would play "
               "without it differs by more than trigger_threshold, or its plan has run out; cosim/control/trigger.py)",
    "trigger_threshold": "event trigger: send when ‖R(Θ − C)‖ > threshold·‖RΘ‖, the forced sampled output over the "
                         "horizon of the new plan Θ against the plant's continuation C (≥ 0)",
    "state_rate_bps": "sensor → controller link (PLANT_STATE frames): rate in bit/s; none = infinitely fast",
    "state_delay_s": "sensor → controller link: propagation delay in seconds",
    "state_loss": "sensor → controller link: loss probability per frame",
    "state_deadline_s": "the controller computes on x[k] when it arrives, if by kT + state_deadline_s (0..T), "
                        "else at that deadline on the last x received; none = T",
}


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


def load_signing_key(path: str | Path) -> bytes:
    """32-byte key from a file holding 32 raw bytes or 64 hex digits (surrounding whitespace allowed)."""
    p = Path(path)
    expected = "32 raw bytes or 64 hexadecimal characters"
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ValueError(f"channel.signing_key_file = {str(p)!r}: cannot read it ({err.strerror}); "
                         f"expected a file of {expected}") from None
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(f"channel.signing_key_file = {str(p)!r}: holds {len(raw)} bytes that are not a key; "
                     f"expected {expected}")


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
    if key == "signing_key_file":
        if not isinstance(value, str):
            raise bad_value(key, value, "a file path (string), or empty for unsigned frames")
        if value:
            load_signing_key(value)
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
