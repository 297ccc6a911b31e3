"""Frame and period accounting of the control direction: every datagram the controller sent ends with
exactly one fate (``FATES``), and each period records what was sent and what the DAC applied."""
from __future__ import annotations

from dataclasses import dataclass, field

FATES = ("delivered", "late", "lost", "rejected")


@dataclass(slots=True)           # one per frame and period: no per-object __dict__ (memory flat over long runs)
class FrameRecord:
    """One datagram the controller sent; ``fate`` is "pending" until it settles."""
    id: int                       # Link datagram id
    k: int
    frag_index: int
    n_bytes: int                  # MAVLink frame length
    fate: str = "pending"         # delivered | late | lost | rejected | pending
    reason: str | None = None     # rejected: FrameError reason (field) / "codec:<field>" / ...; lost: cause
    t_arrival: float | None = None


@dataclass(slots=True)           # one per frame and period: no per-object __dict__ (memory flat over long runs)
class PeriodRecord:
    """What period k sent and what the DAC applied."""
    k: int
    status: str = "applied"       # applied | incomplete | encode_error | compute_overrun  (all but applied → dropout)
    dropout: bool = False         # nothing arrived in time: the pre-arrival rule (channel.dropout) played all period
    payload_bits: int = 0         # EncodedPacket.data_bits
    payload_bytes: int = 0
    frame_bytes: int = 0          # sum of MAVLink frame lengths
    wire_bits: int = 0            # (frame bytes + overhead per datagram) × 8
    n_frames: int = 0
    n_nonzero: int = 0            # nonzero groups of θ[k] before coding (complex: pairs m = 0..M)
    n_values: int = 0             # real values of θ[k] before the budget (complex: 2·pairs − [θ_0 ≠ 0])
    n_sent: int = 0               # groups in the packet, after the budget
    dropped: int = 0              # groups the budget dropped
    value_bits: int = 0           # bits per value actually used (uniform: the budget may lower b)
    quant_error: float | None = None  # ‖θ̂[k] − θ[k]‖₂ when θ̂[k] was delivered (coding + budget error)
    send_s: float = 0.0           # θ[k] handed to the link at kT + send_s (state arrival + compute time)
    arrival_s: float | None = None  # θ̂[k] complete (its last frame arrived) at kT + arrival_s; None: not in time
    error: str | None = None      # encode error message
    frames: list[FrameRecord] = field(default_factory=list)
