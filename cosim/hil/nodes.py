"""The plant node and the controller node as separate processes over UDP (hardware-in-the-loop style).

The nodes are the single-process loop's own pieces (``cosim.assemble``: ``make_plant``, ``Controller``, the
DAC, the codec and ``FrameCodec``), split at the wire. The plant is the clock master::

    t_k     = t0 + k T / s                    wall clock (time.monotonic), s = hil.time_scale
    plant:      wait until t_k; send PLANT_STATE(k, x[k]) to the controller at t_send ≥ t_k
    controller: on PLANT_STATE(k): θ[k] = K(k, x[k]); encode; send SPARSE_CONTROL fragments (→ link → plant)
    plant:      θ̂[k] = the decoded packet if all its fragments arrived by
                d_k = t_send + min(channel.deadline_s / s + hil.deadline_s, T / s),
                else nothing; the actuator plays the previous command until θ̂[k]'s arrival
                (wall time after x[k] was sent × s, in simulated seconds; the knot at or after it) and
                θ̂[k] from there (``cosim.plant.actuator``, channel.dropout: hold | last_value | zero);
                then advance the plant over [kT, (k+1)T) and compute ‖e_k‖² exactly as ``cosim.loop.run``.

``channel.deadline_s`` is the simulated-time deadline of the single-process model (scaled by 1/s like
every link delay); ``hil.deadline_s`` is a wall-clock allowance for what the simulated model idealises
away: the controller's compute time, encoding, the operating system and the forwarder. A frame that
arrives after d_k is *late* (counted, never applied). The plant does not wait for the deadline once θ̂[k]
is complete. If a period's work overruns, the next period starts as soon as possible (its lag is
recorded); the schedule t_k itself never drifts.

Per-period accounting (wall seconds; both nodes stamp CLOCK_MONOTONIC, which is one clock for all
processes and network namespaces of a host): ``latency`` = θ̂[k] complete − x[k] sent (the whole round
trip), ``state_wire`` = x[k] received − sent, ``compute`` = θ[k] handed to the socket − x[k] received
(controller step + encode + framing), ``control_wire`` = θ̂[k] complete − θ[k] handed to the socket, ``slack`` = d_k − θ̂[k] complete
(≥ 0 when in time; a deadline miss has no θ̂ and no slack).

Robustness: a node that hears nothing from its peer for ``hil.peer_lost_periods`` periods records a
``peer_lost`` event (and ``peer_back`` when frames return) and keeps running: the plant under the dropout
policy, the controller waiting for states. A restarted controller fast-forwards its sample-selection
generator to the period it is asked for, so it draws the same samples the uninterrupted run would (its
warm start begins from zero). SIGINT/SIGTERM stop a node at the next check (≤ 50 ms, or after the
current plant step) and it writes an ``end`` record. Each node appends one JSON line per period to its
records file and flushes it, so whatever happened before a crash or Ctrl-C is kept.
"""
from __future__ import annotations

import os
import select
import socket
import sys
import time
from typing import Any

import numpy as np

from channel.codec import encode
from channel.framing import FrameCodec, FrameError

from ..assemble import build_plant_model, codec_settings, control_settings, make_plant, reference_function
from ..config import Config
from ..control.controller import Controller, group_sizes
from ..loop import diverged
from ..model.basis import real_coordinates
from ..model.lti import PeriodModel
from ..model.metrics import nonzeros, simpson_weights
from ..plant.errors import FmuError
from ..plant.actuator import Actuator
from ..network.receiver import ControlReceiver
from ..network.settings import CONTROLLER_ID, SENSOR_ID
from .transport import MAX_DATAGRAM, POLL_S, Records, StopFlag, vec


# ---------------------------------------------------------------------------------------- plant side
class PlantNode:
    """Plant, DAC, sensor and decoder; the clock master of the two-process loop."""

    def __init__(self, cfg: Config, sock: socket.socket, state_to: tuple[str, int], time_scale: float,
                 allowance_s: float, records: Records, stop: StopFlag, peer_lost_periods: int = 3,
                 mirror: tuple[str, int] | None = None):
        self.cfg, self.sock, self.state_to, self.stop = cfg, sock, state_to, stop
        self.records, self.mirror, self.peer_lost_periods = records, mirror, peer_lost_periods
        self.time_scale = float(time_scale)
        plant_ss, self.basis, self.dac = build_plant_model(cfg)
        self.T = self.basis.period
        self.Tw = self.T / self.time_scale
        deadline_s = self.T if cfg["channel.deadline_s"] is None else cfg["channel.deadline_s"]
        self.budget_s = min(deadline_s / self.time_scale + allowance_s, self.Tw)
        self.actuator = Actuator(self.dac, cfg["channel.dropout"], self.basis.kind)
        self.allowance_s = allowance_s
        _, key = codec_settings(cfg)
        self.rx = ControlReceiver(cfg.n_coeffs, cfg["basis.kind"], key)
        self.tx = FrameCodec(*SENSOR_ID, signing_key=key)
        self.reference = reference_function(cfg)
        self.plant = make_plant(cfg, plant_ss, self.dac)      # may build the FMU: before READY
        self.sock.setblocking(False)
        self._mirror_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if mirror else None

    def _send(self, data: bytes, to: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, to)
        except OSError:          # e.g. ECONNREFUSED echoed by an earlier send: the peer is gone, keep going
            pass
        if self._mirror_sock is not None:
            try:
                self._mirror_sock.sendto(data, self.mirror)
            except OSError:
                pass

    def _pump(self, until: float, stop_when_complete: bool) -> float | None:
        """Receive until wall time ``until`` (or θ̂ complete); returns the completion time if it happened."""
        while not self.stop:
            now = time.monotonic()
            if now >= until:
                return None
            ready, _, _ = select.select([self.sock], [], [], min(until - now, POLL_S))
            if not ready:
                continue
            while True:
                try:
                    data = self.sock.recv(MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:                       # ICMP port unreachable from an earlier send
                    continue
                t = time.monotonic()
                if self._mirror_sock is not None:
                    try:
                        self._mirror_sock.sendto(data, self.mirror)
                    except OSError:
                        pass
                if self.rx.feed(data) == "complete" and stop_when_complete:
                    return t
        return None

    def run(self) -> str:
        cfg, T, Tw, s = self.cfg, self.T, self.Tw, self.time_scale
        L = self.dac.steps_per_period
        weights = simpson_weights(L, self.dac.step)
        grid = self.dac.knot_times
        bound = cfg["sim.divergence_bound"]
        verdict, message = "ok", ""
        quiet_periods, peer_lost = 0, False
        x = self.plant.state()
        t0 = time.monotonic()
        self.records.write(event="start", node="plant", pid=os.getpid(), t0=t0, time_scale=s, period_wall_s=Tw,
                           budget_s=self.budget_s, allowance_s=self.allowance_s, periods=cfg["sim.periods"])
        k = -1
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                for k in range(cfg["sim.periods"]):
                    t_k = t0 + k * Tw
                    self._pump(t_k, stop_when_complete=False)          # late frames of k−1 are counted
                    if self.stop:
                        break
                    self.rx.begin(k)
                    t_send = time.monotonic()
                    self._send(self.tx.state_frame(k, x), self.state_to)
                    deadline = t_send + self.budget_s
                    t_done = self._pump(deadline, stop_when_complete=True)
                    theta_hat = self.rx.close()
                    if self.stop and theta_hat is None:
                        break
                    if t_done is not None and t_done > deadline:   # read after the deadline: it was late
                        theta_hat, t_done = None, None
                        self.rx.counts["late"] += 1
                        self.rx.counts["accepted"] -= 1
                        status = "late"
                    else:
                        status = "missed" if theta_hat is None else "applied"
                    # θ̂[k] acts from its arrival: wall time after x[k] was sent, in simulated seconds
                    arrival_s = None if theta_hat is None else (t_done - t_send) * s
                    dac_output = self.actuator.program(theta_hat, arrival_s)
                    applied = self.actuator.played
                    # peer bookkeeping: any valid frame this period counts as a sign of life
                    quiet_periods = 0 if self.rx.period_frames else quiet_periods + 1
                    if not peer_lost and quiet_periods >= self.peer_lost_periods:
                        peer_lost = True
                        self.records.write(event="peer_lost", k=k, since=k - quiet_periods + 1)
                        print(f"cosim node plant: no frames from the controller for {quiet_periods} periods "
                              f"(since k={k - quiet_periods + 1}); applying dropout "
                              f"{cfg['channel.dropout']!r}", file=sys.stderr, flush=True)
                    elif peer_lost and quiet_periods == 0:
                        peer_lost = False
                        self.records.write(event="peer_back", k=k)
                        print(f"cosim node plant: controller frames are back at k={k}", file=sys.stderr, flush=True)
                    t_adv = time.monotonic()
                    trace = self.plant.advance(k, dac_output)
                    x_next = self.plant.state()
                    advance_s = time.monotonic() - t_adv
                    e = trace.y - self.reference(k * T + grid)
                    divergence = diverged(k, x_next, e, bound)
                    if divergence:
                        verdict, message = "unstable", divergence
                        break
                    self.records.write(
                        k=k, status=status, dropout=status != "applied", t_k=t_k, lag_s=t_send - t_k,
                        t_send=t_send, t_done=t_done, deadline=deadline,
                        latency_s=None if t_done is None else t_done - t_send,
                        slack_s=None if t_done is None else deadline - t_done, advance_s=advance_s,
                        peer_lost=peer_lost, x=vec(x), x_next=vec(x_next), theta_hat=vec(applied),
                        arrival_s=arrival_s, actuation_delay_s=self.actuator.actuation_delay_s,
                        error_sq=float(weights @ (e * e)), y=trace.y.tolist(), u=trace.u.tolist())
                    x = x_next
        except FmuError as err:
            verdict, message = "failed", str(err)
        finally:
            self.plant.close()
        if self.stop and verdict == "ok":
            verdict, message = "interrupted", f"plant node stopped by {self.stop.reason} in period k={k}"
        self.records.write(event="end", node="plant", verdict=verdict, message=message, x_final=vec(x),
                           rx=dict(self.rx.counts), rejected_by=dict(self.rx.rejected_by))
        return verdict


# ---------------------------------------------------------------------------------------- controller side
class ControllerNode:
    """Controller K and encoder: answers each PLANT_STATE(k) with the SPARSE_CONTROL fragments of θ[k]."""

    def __init__(self, cfg: Config, sock: socket.socket, control_to: tuple[str, int], time_scale: float,
                 records: Records, stop: StopFlag, peer_lost_periods: int = 3):
        self.cfg, self.sock, self.control_to, self.records, self.stop = cfg, sock, control_to, records, stop
        plant_ss, basis, dac = build_plant_model(cfg)
        settings = control_settings(cfg)
        schedule = None
        if settings.method == "l2-truncated" and settings.truncation == "history":
            from ..loop import run
            schedule = run(cfg.replace(**{"control.method": "l1"})).groups   # as cosim.loop.run does
        self.controller = Controller(PeriodModel(plant_ss, dac), settings, reference_function(cfg),
                                     cfg["sim.seed"], truncation_schedule=schedule)
        self.draws_per_period = int(settings.method == "l1" or (settings.method == "l2-truncated"
                                                                 and schedule is None))
        self.kind = basis.kind
        self.codec, key = codec_settings(cfg)
        self.tx = FrameCodec(*CONTROLLER_ID, signing_key=key)
        self.rx = FrameCodec(*SENSOR_ID, signing_key=key)
        self.peer_timeout_s = peer_lost_periods * basis.period / time_scale
        # a configured compute time c is emulated: θ[k] leaves c/s wall seconds after x[k] arrived
        compute = cfg["control.compute_s"]
        self.compute_wall_s = 0.0 if compute == "measured" else compute / time_scale
        self.sock.setblocking(False)

    def _skip_to(self, k: int, next_k: int) -> None:
        """Periods next_k..k−1 were never asked for: draw their samples so period k draws its own."""
        for _ in range((k - next_k) * self.draws_per_period):
            self.controller.draw_samples()

    def run(self) -> str:
        periods = self.cfg["sim.periods"]
        next_k, last_rx, peer_lost = 0, time.monotonic(), False
        counts = dict.fromkeys(("states", "stale", "rejected", "frames_sent", "send_errors"), 0)
        self.records.write(event="start", node="controller", pid=os.getpid(), t=time.monotonic())
        verdict = "ok"
        while not self.stop:
            now = time.monotonic()
            if not peer_lost and next_k > 0 and now - last_rx > self.peer_timeout_s:
                peer_lost = True
                self.records.write(event="peer_lost", after_k=next_k - 1, t=now)
                print(f"cosim node controller: no state from the plant for {now - last_rx:.3g} s "
                      f"(last k={next_k - 1}); waiting", file=sys.stderr, flush=True)
            ready, _, _ = select.select([self.sock], [], [], POLL_S)
            if not ready:
                continue
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue
            t_rx = time.monotonic()
            try:
                frame = self.rx.parse(data)
                if frame.message != "PLANT_STATE":
                    raise ValueError("unexpected_message")
            except (FrameError, ValueError):
                counts["rejected"] += 1
                continue
            last_rx = t_rx
            if peer_lost:
                peer_lost = False
                self.records.write(event="peer_back", k=frame.k, t=t_rx)
            k = frame.k
            if k < next_k:               # a copy or an old state: θ[k] was answered already
                counts["stale"] += 1
                continue
            counts["states"] += 1
            self._skip_to(k, next_k)
            next_k = k + 1
            x = np.array(frame.x, dtype=np.float64)
            t0 = time.perf_counter_ns()
            theta = self.controller.step(k, x)
            controller_us = (time.perf_counter_ns() - t0) / 1e3
            rec: dict[str, Any] = dict(k=k, t_rx=t_rx, controller_us=controller_us, theta=vec(theta))
            try:
                packet = encode(theta, self.kind, self.codec)
                frames = self.tx.control_frames(k, packet)
            except ValueError as err:
                rec.update(status="encode_error", error=str(err), t_tx=time.monotonic(), n_frames=0)
            else:
                while time.monotonic() < t_rx + self.compute_wall_s:
                    time.sleep(max(0.0, t_rx + self.compute_wall_s - time.monotonic()))
                t_tx = time.monotonic()          # frames handed to the socket (before the first send)
                for f in frames:
                    try:
                        self.sock.sendto(f, self.control_to)
                        counts["frames_sent"] += 1
                    except OSError:
                        counts["send_errors"] += 1
                rec.update(status="sent", t_tx=t_tx, n_frames=len(frames),
                           frame_bytes=sum(map(len, frames)), payload_bits=packet.data_bits,
                           groups_sent=packet.n_support)
            theta_r = real_coordinates(theta, self.kind)
            rec.update(nonzeros=nonzeros(theta, self.cfg["metrics.nonzero_count"]),
                       groups=int(np.count_nonzero(group_sizes(theta_r, self.kind))))
            self.records.write(**rec)
            if k >= periods - 1:
                break
        if self.stop:
            verdict = "interrupted"
        self.records.write(event="end", node="controller", verdict=verdict, reason=self.stop.reason, **counts)
        return verdict
