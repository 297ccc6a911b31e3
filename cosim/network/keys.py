"""The ``channel.*`` configuration keys (flat names here; ``cosim.config`` prefixes them): each one's default
and meaning.  Apart from their checks (``cosim.network.settings``), which need the codec and the delay model:
``cosim keys`` and ``cosim --help`` read this table without importing numpy."""
from __future__ import annotations

from typing import Any

CHANNEL_KEYS: dict[str, Any] = {
    "enabled": False, "rate_bps": None, "delay_s": 0.0, "jitter_s": 0.0, "loss": 0.0, "burst": None,
    "loss_bad": 1.0, "duplicate": 0.0, "reorder": 0.0, "reorder_delay_s": 0.0, "corrupt": 0.0,
    "queue_bytes": None, "index_coding": "auto", "value_coding": "float32", "value_bits": 12,
    "budget_bits": None, "signing_key_file": "", "signing_passphrase_file": "", "dropout": "hold", "deadline_s": None,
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
    "signing_key_file": "MAVLink 2 signing key file (32 raw bytes or 64 hex chars, mode 600); empty = unsigned",
    "signing_passphrase_file": "a file holding a passphrase (mode 600) whose SHA-256 is the signing key, as MAVProxy's "
                               "`signing setup` derives it; instead of signing_key_file",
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
