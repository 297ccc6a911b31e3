"""The networked channel: θ[k] crosses the real wire path, and x[k] comes back as a frame.

Control direction (controller → plant), once per period k::

    θ[k] ─► channel.codec.encode ─► FrameCodec.control_frames ─► Link (simulated time)
         ─► FrameCodec.parse ─► Reassembler ─► channel.codec.decode ─► θ̂[k] and its arrival time

Timing model (simulated time, t_k = k·T from the integer k, never accumulated; DESIGN: time on the wire
is time at the plant):

* The controller hands all fragments of θ[k]'s packet to the link at t_k + ``send_s`` (the loop passes
  the state's arrival plus the compute time), in order; a ``send_s`` outside [0, T) is a
  ``compute_overrun``: nothing is sent.
* θ̂[k] counts if *every* fragment of period k arrived intact by t_k + ``deadline_s`` (default: T, the
  period's end); ``transfer`` returns it with the arrival of the fragment that completed it
  (``Arrival``), and the actuator (``cosim.plant.actuator``) switches to it at the first DAC knot at or
  after that instant.  Otherwise the period delivers nothing (``Arrival(None, None)``, ``dropout``) and
  the actuator's pre-arrival rule (``channel.dropout``) plays for the whole period.  A frame of period k
  that arrives after the deadline is *late*: it is parsed (to keep the signing state honest), counted and
  discarded, even if period k is not over yet.  With an ideal link and no compute time everything arrives
  at exactly t_k: the paper's no-delay loop.

Receiver rules: the shared receive path ``channel.receive.Receiver`` (parse, authenticate, check the
header against this channel's N, basis and codec, reassemble competing candidates, decode; it never
raises). A datagram it refuses is *rejected* with its reason; fragments of an already completed period
are ignored, so nothing is ever applied twice. A packet that is incomplete at the deadline (a fragment
lost, late or rejected) is not applied. Signing (``signing_key``) runs on the simulated clock: frames are
stamped with their send time and checked for freshness against their arrival time, with a window of two
periods (no frame older than that can act: its deadline was at most one period after it was sent).

Accounting, per datagram the controller sent (``channel.periods[k].frames``): exactly one fate of
``delivered`` (arrived intact by its deadline and accepted; also when a sibling fragment failed, see the
period ``status``), ``late``, ``lost`` (by the link: random, burst, queue; or ``in_flight`` — still in
the link when the totals were taken, i.e. at the end of the run) or ``rejected`` (reason). Extra copies
made by the link are counted as ``duplicate`` and never enter the balance
``sent = delivered + late + lost + rejected`` (``totals()["balanced"]``). Datagrams that the controller
did not send (injected into ``channel.link`` by a test or an attacker) are tallied under ``foreign``.

Sensor direction (plant → controller), :meth:`NetworkChannel.sense`: the sensor sends x[k] as a
PLANT_STATE frame (float64, exact) at t_k over a second link (ideal by default); the controller has it
when it arrives (``Sensed.at_s``), if by ``t_k + state_deadline_s`` (default T). If x[k]'s frame is lost,
late or rejected, the controller computes at that deadline with the last state received (a stale x[k'],
k' < k; zeros before any state arrived).
"""
from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np

from channel.codec import CodecConfig, EncodedPacket, empty_packet_bits, encode, index_space
from channel.framing import FrameCodec
from channel.link import Link, LinkConfig, same_instant
from channel.receive import Expected, Receiver

from .accounting import FATES, FrameRecord, PeriodRecord
from .ideal import Arrival, Sensed
from .keys import CHANNEL_KEYS
from .settings import (CONTROLLER_ID, DROPOUT_POLICIES, SENSOR_ID, SIGNING_T0, bad_value, check_channel_key,
                       codec_config, signing_secret)

_FATE_OF = {"complete": "delivered", "accepted": "delivered", "ignored": "delivered", "late": "late",
            "rejected": "rejected", "foreign": "rejected"}


def _outcome(kind: str, reason: str | None, d) -> str:
    from channel.capture import outcome_text
    return outcome_text(kind, reason, d.duplicate, d.corrupted)


def _norm(d: np.ndarray) -> float:
    """‖d‖₂ of a vector or a plan (flattened) as ``np.linalg.norm`` computes it — √(Re·Re + Im·Im) for complex, √(d·d)
    for real, the same operations — without its dispatch (a µs a period)."""
    d = d.ravel()
    if d.dtype.kind == "c":
        re, im = d.real, d.imag
        return math.sqrt(float(re.dot(re) + im.dot(im)))
    return math.sqrt(float(d.dot(d)))


def _check_deadline(name: str, value: float, period_s: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= period_s):
        raise ValueError(f"{name} = {value!r}: must be in [0, T = {period_s:g}] seconds")
    return value


class NetworkChannel:
    """θ[k] → frames → link → θ̂[k], with the timing model and accounting of the module docstring."""

    def __init__(self, n_coeffs: int, basis_kind: str, period_s: float, codec: CodecConfig | None = None,
                 link: LinkConfig | None = None, state_link: LinkConfig | None = None,
                 signing_key: bytes | None = None, dropout: str = "hold", deadline_s: float | None = None,
                 state_deadline_s: float | None = None, horizon: int = 1) -> None:
        if basis_kind not in ("real", "complex"):
            raise ValueError(f"basis_kind = {basis_kind!r}: must be 'real' or 'complex'")
        if basis_kind == "complex" and n_coeffs % 2 == 0:
            raise ValueError(f"n_coeffs = {n_coeffs}: the complex basis needs odd N = 2M+1")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s = {period_s!r}: must be > 0")
        if dropout not in DROPOUT_POLICIES:
            raise ValueError(f"dropout = {dropout!r}: must be one of {', '.join(DROPOUT_POLICIES)}")
        self.n_coeffs, self.basis_kind, self.period_s = int(n_coeffs), basis_kind, float(period_s)
        self.horizon = int(horizon)                    # plans of H periods per packet (SPARSE_PLAN), 1: θ[k]
        self.codec = codec or CodecConfig()
        n = index_space(self.n_coeffs, basis_kind)
        if self.codec.budget_bits is not None:
            empty = empty_packet_bits(self.codec.index_coding, n)
            if self.codec.budget_bits < empty:
                raise ValueError(f"budget_bits = {self.codec.budget_bits}: even an empty packet needs {empty} "
                                 f"bits with index_coding={self.codec.index_coding!r} (n = {n})")
        self.dropout = dropout
        # none = the end of the period: a command (a state) counts whenever it arrives within period k
        self.deadline_s = _check_deadline("deadline_s", self.period_s if deadline_s is None else deadline_s,
                                          self.period_s)
        self.state_deadline_s = _check_deadline("state_deadline_s", self.period_s if state_deadline_s is None
                                                else state_deadline_s, self.period_s)
        self.signed = signing_key is not None
        self.link = Link(link or LinkConfig())
        self.state_link = Link(state_link or LinkConfig(seed=(link.seed + 1) if link else 1))
        self._key = signing_key
        self._now = 0.0                                # simulated time: the signing clock of every endpoint
        self._replay_window = max(1, int(2 * self.period_s * 1e5))
        self._tx = FrameCodec(*CONTROLLER_ID, signing_key=signing_key, clock=self._signing_clock)
        self._sensor_tx = FrameCodec(*SENSOR_ID, signing_key=signing_key, clock=self._signing_clock)
        self._rx = Receiver(Expected("SPARSE_CONTROL", CONTROLLER_ID, self.n_coeffs, basis_kind, self.codec,
                                     horizon=self.horizon), signing_key, self._signing_clock, self._replay_window)
        self._state_rx: Receiver | None = None         # built at the first sense(): it learns n_states
        self._k = -1                                   # period being decided
        self._complete_at: float | None = None         # arrival of the frame that completed θ̂[k]
        self._copy_first: dict[int, tuple[str, str | None]] = {}  # link copy seen before its original
        self._frames: dict[int, FrameRecord] = {}      # by Link id
        self._pending: set[int] = set()
        self.periods: list[PeriodRecord] = []
        self.duplicates: dict[str, int] = {}           # link copies: receiver outcome -> count
        self.foreign: dict[str, int] = {}              # datagrams not sent by the controller
        self.capture = None                            # a channel.capture.LinkCapture: every datagram to files
        # sensor direction
        self._sense_k = -1
        self._x_last: np.ndarray | None = None
        self._x_last_k: int | None = None
        self._plan_last: int | None = None             # the plan period the newest state reported
        self.state_counts = dict.fromkeys(("sent", "fresh", "stale", "rejected", "duplicate"), 0)
        self.state_rejected: dict[str, int] = {}
        self.state_age: list[int | None] = []          # k − k' of the state used in period k (None: none yet)
        self._sensing: tuple[np.ndarray, float | None] = (np.zeros(0), None)
        self._open: tuple[PeriodRecord, np.ndarray] | None = None

    # -------------------------------------------------------------------------------- construction
    @classmethod
    def from_config(cls, section: dict[str, Any], n_coeffs: int, basis_kind: str, period_s: float,
                    seed: int, horizon: int = 1) -> NetworkChannel:
        """Build from the flat ``channel.*`` keys (``CHANNEL_KEYS``; missing keys take the defaults).

        ``enabled`` is for the caller (whether to use a network channel at all); the channel is built
        either way. The control link is seeded with ``seed``, the state link (``state_*`` keys, ideal by
        default) with ``seed + 1``.
        """
        v = {k: check_channel_key(k, d) for k, d in CHANNEL_KEYS.items()}
        for key, value in section.items():
            v[key] = check_channel_key(key, value)
        for key in ("deadline_s", "state_deadline_s"):
            if v[key] is not None and v[key] > period_s:
                raise bad_value(key, v[key], f"in [0, T = {period_s:g}] seconds")
        link = LinkConfig(rate_bps=v["rate_bps"], queue_bytes=v["queue_bytes"], delay_s=v["delay_s"],
                          jitter_s=v["jitter_s"], loss=v["loss"], burst=v["burst"], loss_bad=v["loss_bad"],
                          duplicate=v["duplicate"], reorder=v["reorder"], reorder_delay_s=v["reorder_delay_s"],
                          corrupt=v["corrupt"], seed=int(seed))
        codec = codec_config(v)
        key = signing_secret(v)
        state_link = LinkConfig(rate_bps=v["state_rate_bps"], delay_s=v["state_delay_s"], loss=v["state_loss"],
                                seed=int(seed) + 1)
        return cls(n_coeffs, basis_kind, period_s, codec=codec, link=link, state_link=state_link,
                   signing_key=key, dropout=v["dropout"], deadline_s=v["deadline_s"],
                   state_deadline_s=v["state_deadline_s"], horizon=horizon)

    def _signing_clock(self) -> int:
        return SIGNING_T0 + int(round(self._now * 1e5))

    @property
    def transmitter(self) -> FrameCodec:
        """The controller side's frame builder (its signing key and timestamps)."""
        return self._tx

    # -------------------------------------------------------------------------------- control path
    def transfer(self, k: int, theta: np.ndarray, send_s: float = 0.0) -> Arrival:
        """Send θ[k] at kT + ``send_s``, receive until kT + deadline_s; θ̂[k] and when its last frame arrived
        (``Arrival(None, None)`` when it did not arrive complete within the deadline)."""
        self.transfer_send(k, theta, send_s)
        return self.transfer_collect(k)

    def transfer_deadline(self, k: int) -> float:
        """When period k's θ̂ is decided: kT + deadline_s, up to rounding (``channel.link.same_instant``), so a
        frame sent at kT with a delay of deadline_s is on time whichever way the sums of floats round (it
        switches at knot L).  Before, the horizon was min(kT + deadline_s, (k+1)T), which rounding put an ulp
        before such an arrival in 35 of 505 periods at a fixed delay of T."""
        t = k * self.period_s + self.deadline_s
        return t + same_instant(t)

    def transfer_send(self, k: int, theta: np.ndarray, send_s: float = 0.0) -> None:
        """The first half of ``transfer``: θ[k]'s frames handed to the link at kT + ``send_s``."""
        if k <= self._k:
            raise ValueError(f"transfer(k={k}) after period {self._k}: periods must increase")
        self._k = k
        t_k = k * self.period_s
        rec = PeriodRecord(k=k, send_s=float(send_s))
        theta = None if theta is None else np.asarray(theta)
        packet = None
        if theta is None:                          # event-triggered: the controller decided not to send
            rec.status = "not_sent"
        elif not (math.isfinite(send_s) and 0.0 <= send_s < self.period_s):
            rec.status, rec.error = "compute_overrun", (f"θ[{k}] would leave {send_s:.6g} s after kT, not within the "
                                                       f"period T = {self.period_s:g} s: not sent")
        else:
            try:
                packet = encode(theta, self.basis_kind, self.codec)
            except ValueError as err:
                rec.status, rec.error = "encode_error", str(err)
        self._rx.begin(k)
        self._complete_at = None
        if packet is not None:
            self._now = t_k + send_s
            self._send(t_k + send_s, k, packet, theta, rec)
        self._open = (rec, theta)

    def transfer_collect(self, k: int) -> Arrival:
        """The second half of ``transfer``: receive until ``transfer_deadline(k)``; θ̂[k] or nothing."""
        rec, theta = self._open
        t_k = k * self.period_s
        for d in self.link.deliver_until(self.transfer_deadline(k)):
            self._now = d.t_arrival
            self._receive(d)
        theta_hat, revised = self._rx.close()
        for id_, why in revised.items():              # fragments of a packet that failed to decode
            fr = self._frames.get(id_)
            if fr is not None:
                self._set_fate(fr, "rejected", why, fr.t_arrival)
        self._settle_lost()
        if self.capture is not None:
            self._capture_settle()
        arrived = self._complete_at
        self.periods.append(rec)
        if theta_hat is None:
            if rec.status == "applied":
                rec.status = "incomplete"
            rec.dropout = rec.status != "not_sent"     # not sending on purpose is not a dropout
            return Arrival(None, None)
        rec.quant_error = _norm(theta_hat - theta)
        rec.arrival_s = arrived - t_k
        return Arrival(theta_hat.copy(), rec.arrival_s)

    def _send(self, t_send: float, k: int, packet: EncodedPacket, theta: np.ndarray, rec: PeriodRecord) -> None:
        half = theta if self.basis_kind == "real" else theta[..., self.n_coeffs // 2:]     # a plan: every row's
        rec.n_nonzero = int(np.count_nonzero(half))
        rec.n_values = rec.n_nonzero if self.basis_kind == "real" else \
            2 * rec.n_nonzero - int(np.count_nonzero(half[..., 0]))
        rec.n_sent = packet.n_support
        rec.dropped = rec.n_nonzero - rec.n_sent
        rec.value_bits = packet.value_bits
        rec.payload_bits, rec.payload_bytes = packet.data_bits, len(packet.data)
        frames = self._tx.control_frames(k, packet)
        overhead = self.link.cfg.overhead_bytes
        for i, frame in enumerate(frames):
            id_ = self.link.send(t_send, frame, tag=("control", k, i))
            if self.capture is not None:
                self.capture.sent("control", t_send, frame, id_)
            fr = FrameRecord(id=id_, k=k, frag_index=i, n_bytes=len(frame))
            self._frames[id_] = fr
            self._pending.add(id_)
            rec.frames.append(fr)
        rec.n_frames = len(frames)
        rec.frame_bytes = sum(len(f) for f in frames)
        rec.wire_bits = 8 * (rec.frame_bytes + overhead * len(frames))

    def _receive(self, d) -> None:
        """One datagram copy through the receive path; accounting by the link's id."""
        out = self._rx.feed(d.data, tag=d.id)
        kind, reason = out.kind, out.reason
        if self.capture is not None:
            self.capture.received("control", d.t_arrival, d.data, _outcome(kind, reason, d))
        if kind == "complete":
            self._complete_at = d.t_arrival
        key = kind if reason is None else f"{kind}:{reason}"
        if d.duplicate:
            self.duplicates[key] = self.duplicates.get(key, 0) + 1
            self._copy_first.setdefault(d.id, (kind, reason))
            return
        fr = self._frames.get(d.id)
        if fr is None:
            self.foreign[key] = self.foreign.get(key, 0) + 1
            return
        if kind == "duplicate":                        # the link's copy arrived first and was taken
            kind, reason = self._copy_first.pop(d.id, ("ignored", None))
        self._copy_first.pop(d.id, None)
        self._set_fate(fr, _FATE_OF[kind], reason, d.t_arrival)

    def _capture_settle(self) -> None:
        """Tell the capture the fates known now (the sender's comments), then let it write what is settled."""
        cap = self.capture
        for id_ in cap.pending("control"):
            fr = self._frames.get(id_)
            if fr is not None and fr.fate != "pending":
                cap.settle("control", id_, None if fr.fate == "delivered" else
                           fr.fate + (f": {fr.reason}" if fr.reason else ""))
        for id_ in cap.pending("state"):
            f = self.state_link.fate(id_)
            if f.state != "in_flight":
                cap.settle("state", id_, None if f.state == "delivered" else f"{f.state}: {f.cause}")
        cap.flush()

    def _set_fate(self, fr: FrameRecord, fate: str, reason: str | None, t: float | None) -> None:
        fr.fate, fr.reason, fr.t_arrival = fate, reason, t
        self._pending.discard(fr.id)

    def _settle_lost(self) -> None:
        for id_ in list(self._pending):
            f = self.link.fate(id_)
            if f.state == "lost":
                self._set_fate(self._frames[id_], "lost", f.cause, None)

    # -------------------------------------------------------------------------------- sensor path
    def sense(self, k: int, x: np.ndarray, plan_first: int | None = None) -> Sensed:
        """Send x[k] at kT over the state link; the controller has x[k] when its frame arrives, if by
        kT + state_deadline_s; otherwise, at the deadline, the newest state it received (a stale x[k'] if
        x[k] is lost, late or rejected; zeros if none yet).  Over an ideal link: x[k] at kT."""
        self.sense_send(k, x, plan_first)
        return self.sense_collect(k, self.sense_deadline(k))

    def sense_deadline(self, k: int) -> float:
        """kT + state_deadline_s, up to rounding (as ``transfer_deadline``)."""
        t = k * self.period_s + self.state_deadline_s
        return t + same_instant(t)

    def sense_send(self, k: int, x: np.ndarray, plan_first: int | None = None) -> None:
        """The first half of ``sense``: x[k]'s frame handed to the state link at kT (with ``plan_first``, the
        newest plan the plant holds, for event-triggered sending; None: the frame without it)."""
        if k <= self._sense_k:
            raise ValueError(f"sense(k={k}) after period {self._sense_k}: periods must increase")
        self._sense_k = k
        x = np.asarray(x, dtype=np.float64).ravel()
        t_k = k * self.period_s
        if self._state_rx is None:
            self._state_rx = Receiver(Expected("PLANT_STATE", SENSOR_ID, n_states=x.size), self._key,
                                      self._signing_clock, self._replay_window)
        self._state_rx.window(0, k)                    # any state of a period that has begun
        self._now = t_k
        frame = self._sensor_tx.state_frame(k, x, plan_first)
        id_ = self.state_link.send(t_k, frame, tag=("state", k))
        if self.capture is not None:
            self.capture.sent("state", t_k, frame, id_)
        self.state_counts["sent"] += 1
        self._sensing = (x, None)                      # x[k] as sent, and when its frame arrived

    def sense_collect(self, k: int, until: float) -> Sensed | None:
        """The second half of ``sense``: what the state link delivers by ``until``.  The state the
        controller computes from, as soon as x[k] itself arrived or ``until`` reaches the deadline; None
        before either (a caller that waits on a shared medium asks again later)."""
        x, fresh_at = self._sensing
        t_k = k * self.period_s
        deadline = self.sense_deadline(k)
        for d in self.state_link.deliver_until(min(until, deadline)):
            self._now = d.t_arrival
            out = self._state_rx.feed(d.data)
            if self.capture is not None:
                self.capture.received("state", d.t_arrival, d.data, _outcome(out.kind, out.reason, d))
            if d.duplicate:
                self.state_counts["duplicate"] += 1
            if out.kind in ("rejected", "foreign"):
                if not d.duplicate:
                    self.state_counts["rejected"] += 1
                    self.state_rejected[out.reason] = self.state_rejected.get(out.reason, 0) + 1
                continue
            if out.kind != "accepted":                 # a copy of a state already taken
                continue
            frame = out.frame
            self.state_counts["fresh" if frame.k == k else "stale"] += 1
            if frame.k == k and fresh_at is None:
                fresh_at = d.t_arrival - t_k
            if self._x_last_k is None or frame.k > self._x_last_k:
                self._x_last, self._x_last_k, self._plan_last = out.value, frame.k, frame.plan_first
        self._sensing = (x, fresh_at)
        if fresh_at is None and until < deadline:
            return None
        at = self.state_deadline_s if fresh_at is None else fresh_at
        if self._x_last is None:
            self.state_age.append(None)
            return Sensed(np.zeros_like(x), at)
        self.state_age.append(k - self._x_last_k)
        return Sensed(self._x_last.copy(), at, self._plan_last)

    # -------------------------------------------------------------------------------- reports
    def totals(self) -> dict[str, Any]:
        """Frame fates of the control direction (pending frames count as lost, cause ``in_flight``)."""
        self._settle_lost()
        t: dict[str, Any] = {"sent": len(self._frames), **dict.fromkeys(FATES, 0), "lost_in_flight": 0}
        lost_by, rejected_by = {}, {}
        for fr in self._frames.values():
            fate, reason = fr.fate, fr.reason
            if fate == "pending":
                fate, reason = "lost", "in_flight"
                t["lost_in_flight"] += 1
            t[fate] += 1
            if fate == "lost":
                lost_by[reason] = lost_by.get(reason, 0) + 1
            elif fate == "rejected":
                rejected_by[reason] = rejected_by.get(reason, 0) + 1
        t["lost_by_cause"], t["rejected_by_reason"] = lost_by, rejected_by
        t["duplicate"] = sum(self.duplicates.values())
        t["duplicate_outcomes"] = dict(self.duplicates)
        t["foreign"] = dict(self.foreign)
        t["balanced"] = t["sent"] == sum(t[f] for f in FATES)
        statuses: dict[str, int] = {}
        for p in self.periods:
            statuses[p.status] = statuses.get(p.status, 0) + 1
        t["periods"] = len(self.periods)
        t["periods_by_status"] = statuses
        t["dropout_periods"] = sum(p.dropout for p in self.periods)
        return t

    def summary(self, period_s: float | None = None) -> dict[str, Any]:
        """Bits per period and bit rate, against dense float32 (N·32) and 7-bit-index + float32 pairs."""
        T = self.period_s if period_s is None else float(period_s)
        sent = [p for p in self.periods if p.status != "encode_error"]
        idx_w = (self.n_coeffs - 1).bit_length()        # 7 for N = 101
        mean = (lambda a: float(np.mean(a)) if len(a) else math.nan)
        wire = mean([p.wire_bits for p in sent])
        return {
            "periods": len(self.periods),
            "mean_payload_bits": mean([p.payload_bits for p in sent]),
            "mean_frame_bytes": mean([p.frame_bytes for p in sent]),
            "mean_wire_bits": wire,
            "bit_rate_bps": wire / T if sent else math.nan,
            "dense_float32_bits": 32 * self.n_coeffs,
            "index_float32_pairs_bits": mean([p.n_values * (idx_w + 32) for p in sent]),
            "index_bits_per_pair": idx_w,
            "mean_nonzero_groups": mean([p.n_nonzero for p in sent]),
            "mean_sent_groups": mean([p.n_sent for p in sent]),
            "budget_dropped_groups": int(sum(p.dropped for p in sent)),
            "dropout_periods": int(sum(p.dropout for p in self.periods)),
            "dropout_policy": self.dropout,
            "deadline_s": self.deadline_s,
            "max_quant_error": max((p.quant_error for p in sent if p.quant_error is not None), default=None),
            "frames": {k: v for k, v in self.totals().items() if k not in ("periods",)},
            "link": {**asdict(self.link.stats), "lost": self.link.stats.lost},
            "state": {**self.state_counts, "rejected_by_reason": dict(self.state_rejected),
                      "link": asdict(self.state_link.stats)},
        }
