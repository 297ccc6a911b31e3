"""The plant side's receiver of SPARSE_CONTROL datagrams from a real socket (the HIL plant node)."""
from __future__ import annotations

import numpy as np

from channel.codec import CodecError, decode
from channel.framing import FrameCodec, FrameError, Reassembler

from .settings import CONTROLLER_ID


class ControlReceiver:
    """Plant-side receiver of SPARSE_CONTROL datagrams: parse, reassemble, decode (never raises).

    The rules are those of ``cosim.network.channel.NetworkChannel``: a frame of an earlier period, or of the
    current one after its decision, is ``late``; a frame claiming a period not yet begun, a PLANT_STATE,
    or anything FrameCodec/Reassembler/decode refuses is ``rejected`` (with its reason); a fragment of an
    already complete packet is ``ignored``.
    """

    def __init__(self, n_coeffs: int, basis_kind: str, signing_key: bytes | None):
        self.n_coeffs, self.basis_kind = n_coeffs, basis_kind
        self._rx = FrameCodec(*CONTROLLER_ID, signing_key=signing_key)
        self._reassembler = Reassembler()
        self.k = -1
        self.open = False
        self.theta_hat: np.ndarray | None = None
        self.counts = dict.fromkeys(("accepted", "late", "rejected", "ignored"), 0)
        self.rejected_by: dict[str, int] = {}
        self.period_frames = 0                   # valid frames (any period) seen since begin()

    def begin(self, k: int) -> None:
        self.k, self.open, self.theta_hat, self.period_frames = k, True, None, 0

    def close(self) -> np.ndarray | None:
        self.open = False
        return self.theta_hat

    def _reject(self, reason: str) -> str:
        self.counts["rejected"] += 1
        self.rejected_by[reason] = self.rejected_by.get(reason, 0) + 1
        return "rejected"

    def feed(self, data: bytes) -> str:
        try:
            frame = self._rx.parse(data)
        except FrameError as err:
            return self._reject(f"{err.reason.value}({err.field})")
        if frame.message != "SPARSE_CONTROL":
            return self._reject("unexpected_message")
        if frame.k > self.k:
            return self._reject("future_period")
        self.period_frames += 1
        if frame.k < self.k or not self.open:
            self.counts["late"] += 1
            return "late"
        if self.theta_hat is not None:
            self.counts["ignored"] += 1
            return "ignored"
        try:
            packet = self._reassembler.add(frame)
            if packet is None:
                self.counts["accepted"] += 1
                return "accepted"
            theta_hat = decode(packet)
            if theta_hat.size != self.n_coeffs or packet.basis != self.basis_kind:
                raise CodecError("n_coeffs", f"packet has N={theta_hat.size} ({packet.basis})")
        except FrameError as err:
            return self._reject(f"{err.reason.value}({err.field})")
        except CodecError as err:
            return self._reject(f"codec({err.field})")
        self.counts["accepted"] += 1
        self.theta_hat = theta_hat
        return "complete"
