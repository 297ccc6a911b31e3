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

The wire is untrusted (DESIGN). Each node receives through ``channel.receive.Receiver`` — source address
(when the peer's is known), frame, signature and freshness, sender ids, period window, header against
this node's N, basis and codec (or n_states), competing reassembly candidates, decode — so a datagram
costs at most a header's worth of work unless it can be the peer's, and is a counted outcome, never an
exception. The controller answers a PLANT_STATE only for a period that can have begun: k from the next
unanswered one up to the schedule's current period + 1 (from the plant's clock origin t0 when ``cosim
hil`` hands it over, else extrapolated from the last state it answered) and below ``sim.periods``; so a
forged k can neither end the controller, nor make it skip ahead, nor cost more than the draws of the
periods it skips. It ends after the last period once the plant has gone quiet, not on a frame.

Robustness: a node that hears nothing from its peer for ``hil.peer_lost_periods`` periods records a
``peer_lost`` event (and ``peer_back`` when frames return) and keeps running: the plant under the dropout
policy, the controller waiting for states.  An event-triggered controller (``channel.trigger = event``) is
silent on purpose: the plant allows H − 1 more quiet periods with plans of H (the controller must send when
a plan runs out) and reports no silence at all with H = 1.  Plans (``control.horizon``) and triggering run as
in ``cosim.loop``: the plant's actuator buffers plans and reports the newest in PLANT_STATE, the controller
node plans and decides with ``cosim.control.trigger``. A restarted controller fast-forwards its sample-selection
generator to the period it is asked for, so it draws the same samples the uninterrupted run would (its
warm start begins from zero). An error in one period (the controller step, encoding) is recorded with
that period and the node goes on (its verdict is then ``degraded``); an error outside a period ends it
with verdict ``failed``. SIGINT/SIGTERM stop a node at the next check (≤ 50 ms, or after the current
plant step) and it writes an ``end`` record. Each node appends one JSON line per period to its records
file and flushes it, so whatever happened before a crash or Ctrl-C is kept.
"""
from __future__ import annotations

import os
import select
import socket
import sys
import time
import traceback
from typing import Any

import numpy as np

from channel.capture import outcome_text
from channel.codec import encode
from channel.framing import FrameCodec
from channel.receive import Expected, Receiver

from ..assemble import build_plant_model, control_settings, make_plant, reference_function
from ..config import Config
from ..control.controller import Controller, group_sizes
from ..loop import diverged
from ..model.basis import real_coordinates
from ..model.lti import PeriodModel
from ..model.metrics import PeriodError, nonzeros
from ..model.reference import PeriodSamples
from ..plant.errors import FmuError
from ..plant.actuator import Actuator
from ..network.settings import CONTROLLER_ID, SENSOR_ID, codec_config
from .transport import MAX_DATAGRAM, POLL_S, Records, StopFlag, vec

SIGNS_OF_LIFE = ("complete", "accepted", "ignored", "late", "duplicate")   # outcomes of a peer's frame


MIN_REPLAY_WINDOW_S = 0.5    # floor: an OS stall at a high time scale must not turn late frames into replays


def replay_window(period_wall_s: float, allowance_s: float) -> int:
    """Signing freshness window (10 us units): two periods plus the allowance, at least
    ``MIN_REPLAY_WINDOW_S`` — a frame older than that by the receiver's clock cannot act any more (its
    deadline was at most one period after it was sent); older ones, and copies inside it, are refused."""
    return int(max(2 * period_wall_s + allowance_s, MIN_REPLAY_WINDOW_S) * 1e5)


#: datagrams read per wake-up before the clock is looked at again: one select() per batch, not per datagram,
#: so a flood costs a receive call per datagram and the caller is held past ``until`` by one batch at most
READ_BATCH = 64


def drain(sock: socket.socket, until: float, handle) -> bool:
    """Hand every datagram that arrives before wall time ``until`` to ``handle(data, source, t)`` (``sock``
    non-blocking), reading in batches of ``READ_BATCH`` after each wake-up; stops early when ``handle``
    returns True (then True)."""
    while True:
        now = time.monotonic()
        if now >= until:
            return False
        if not select.select([sock], [], [], min(until - now, POLL_S))[0]:
            return False
        for _ in range(READ_BATCH):
            try:
                data, source = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:                          # ICMP port unreachable from an earlier send
                continue
            if handle(data, source, time.monotonic()):
                return True


# ---------------------------------------------------------------------------------------- plant side
class PlantNode:
    """Plant, DAC, sensor and decoder; the clock master of the two-process loop."""

    def __init__(self, cfg: Config, sock: socket.socket, state_to: tuple[str, int], time_scale: float,
                 allowance_s: float, records: Records, stop: StopFlag, peer_lost_periods: int = 3,
                 mirror: tuple[str, int] | None = None, signing_key: bytes | None = None,
                 control_from: tuple[str, int] | None = None, t0: float | None = None):
        self.cfg, self.sock, self.state_to, self.stop = cfg, sock, state_to, stop
        self.records, self.mirror, self.peer_lost_periods = records, mirror, peer_lost_periods
        self.capture = None                   # a channel.capture.LinkCapture of this node's two sides (--capture)
        self.time_scale = float(time_scale)
        plant_ss, self.basis, self.dac = build_plant_model(cfg)
        self.feedthrough = plant_ss.d       # the period error's jump of y at a jump of u (the loop's model's d)
        self.T = self.basis.period
        self.Tw = self.T / self.time_scale
        deadline_s = self.T if cfg["channel.deadline_s"] is None else cfg["channel.deadline_s"]
        self.budget_s = min(deadline_s / self.time_scale + allowance_s, self.Tw)
        self.actuator = Actuator(self.dac, cfg["channel.dropout"], self.basis.kind)
        self.allowance_s = allowance_s
        codec = codec_config(cfg.section("channel"))
        self.signed = signing_key is not None
        self.t0 = t0
        self.rx = Receiver(Expected("SPARSE_CONTROL", CONTROLLER_ID, cfg.n_coeffs, cfg["basis.kind"], codec,
                                    source=control_from, horizon=cfg["control.horizon"]), signing_key,
                           replay_window=replay_window(self.Tw, allowance_s))
        self.tx = FrameCodec(*SENSOR_ID, signing_key=signing_key)
        # plans (control.horizon > 1) and event triggering: the actuator's plan buffer, as cosim.loop
        self.reports = cfg["channel.trigger"] == "event"
        self.planned = cfg["control.horizon"] > 1 or self.reports
        # an event-triggered controller is silent on purpose: for up to H − 1 periods with a plan (it must send
        # when the plan runs out), for as long as it likes with H = 1 (then silence says nothing: not reported)
        H = cfg["control.horizon"]
        self.quiet_limit = (peer_lost_periods + H - 1 if H > 1 else float("inf")) if self.reports \
            else peer_lost_periods
        self.reference = reference_function(cfg)
        self.plant = make_plant(cfg, plant_ss, self.dac)      # may build the FMU: before READY
        self.sock.setblocking(False)
        self._mirror_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if mirror else None

    def _send(self, data: bytes, to: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, to)
        except OSError:          # e.g. ECONNREFUSED echoed by an earlier send: the peer is gone, keep going
            pass
        self._mirror_copy(data)
        if self.capture is not None:
            self.capture.sent("state", time.time(), data, dst=to)

    def _mirror_copy(self, data: bytes) -> None:
        """A copy to the watcher (--mirror), if any, of every datagram sent and every one received from the peer's
        address (not a flood from elsewhere: the source check comes first); never fails the node."""
        if self._mirror_sock is not None:
            try:
                self._mirror_sock.sendto(data, self.mirror)
            except OSError:
                pass

    def _pump(self, until: float, stop_when_complete: bool) -> float | None:
        """Receive until wall time ``until`` (or θ̂ complete); returns the completion time if it happened."""
        done: list[float] = []

        def handle(data: bytes, source, t: float) -> bool:
            out = self.rx.feed(data, source=source)      # the source check first: a flood costs little
            if not (out.kind == "foreign" and out.reason == "source"):
                self._mirror_copy(data)                  # the watcher sees what came from the peer's address
            if self.capture is not None:
                self.capture.received("control", time.time(), data, outcome_text(out.kind, out.reason), src=source)
            if out.kind in SIGNS_OF_LIFE:
                self.peer_frames += 1
            if out.kind == "complete":
                done.append(t)
                return stop_when_complete
            return bool(self.stop)

        while not self.stop and time.monotonic() < until:
            if drain(self.sock, min(until, time.monotonic() + POLL_S), handle) and done:
                return done[0]
        return done[0] if done else None

    def run(self) -> str:
        cfg, T, Tw, s = self.cfg, self.T, self.Tw, self.time_scale
        L = self.dac.steps_per_period
        period_error = PeriodError(self.dac, self.feedthrough)
        reference_knots = PeriodSamples(self.reference, T, self.dac.knot_times, periods=cfg["sim.periods"])
        bound = cfg["sim.divergence_bound"]
        verdict, message = "ok", ""
        quiet_periods, peer_lost = 0, False
        x = self.plant.state()
        t0 = time.monotonic() if self.t0 is None else self.t0
        self.peer_frames = 0
        self.records.write(event="start", node="plant", pid=os.getpid(), t0=t0, time_scale=s, period_wall_s=Tw,
                           budget_s=self.budget_s, allowance_s=self.allowance_s, periods=cfg["sim.periods"],
                           signed=self.signed)
        k = -1
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                for k in range(cfg["sim.periods"]):
                    t_k = t0 + k * Tw
                    self._pump(t_k, stop_when_complete=False)          # late frames of k−1 are counted
                    if self.stop:
                        break
                    self.rx.begin(k)
                    self.peer_frames = 0
                    t_send = time.monotonic()
                    report = self.actuator.plan_first if self.reports else None
                    self._send(self.tx.state_frame(k, x, report), self.state_to)
                    deadline = t_send + self.budget_s
                    t_done = self._pump(deadline, stop_when_complete=True)
                    theta_hat, _ = self.rx.close()
                    if self.stop and theta_hat is None:
                        break
                    if t_done is not None and t_done > deadline:   # read after the deadline: it was late
                        theta_hat, t_done = None, None
                        self.rx.counts["late"] += 1
                        self.rx.counts["complete"] -= 1
                        status = "late"
                    else:
                        status = "missed" if theta_hat is None else "applied"
                    # θ̂[k] acts from its arrival: wall time after x[k] was sent, in simulated seconds
                    arrival_s = None if theta_hat is None else (t_done - t_send) * s
                    if self.planned:
                        dac_output = self.actuator.program_plan(
                            k, None if theta_hat is None else np.atleast_2d(theta_hat), arrival_s)
                    else:
                        dac_output = self.actuator.program(theta_hat, arrival_s)
                    applied = self.actuator.played
                    src = self.actuator.source if self.planned else None
                    # peer bookkeeping: any valid frame this period counts as a sign of life
                    quiet_periods = 0 if self.peer_frames else quiet_periods + 1
                    if not peer_lost and quiet_periods >= self.quiet_limit:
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
                    e = trace.y - reference_knots(k)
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
                        error_sq=period_error(e, trace.u, trace.u_left, dac_output.switch), y=trace.y.tolist(),
                        u=trace.u.tolist(), u_left=trace.u_left.tolist(),
                        **({"plan_first": None if src is None else src[0], "plan_entry": None if src is None
                            else src[1]} if self.planned else {}))
                    x = x_next
            if not self.stop and verdict == "ok":        # frames of the last period still on their way are late
                self.rx.close()
                self._pump(time.monotonic() + min(Tw, 0.1), stop_when_complete=False)
        except FmuError as err:
            verdict, message = "failed", str(err)
        except Exception as err:                         # a bug: end with a record, not a bare traceback
            verdict, message = "failed", f"plant node error in period k={k}: {err!r}\n{traceback.format_exc()}"
        finally:
            self.plant.close()
        if self.stop and verdict == "ok":
            verdict, message = "interrupted", f"plant node stopped by {self.stop.reason} in period k={k}"
        self.records.write(event="end", node="plant", verdict=verdict, message=message, x_final=vec(x),
                           rx=self.rx.summary())
        return verdict


# ---------------------------------------------------------------------------------------- controller side
class ControllerNode:
    """Controller K and encoder: answers each PLANT_STATE(k) with the SPARSE_CONTROL fragments of θ[k]."""

    def __init__(self, cfg: Config, sock: socket.socket, control_to: tuple[str, int], time_scale: float,
                 records: Records, stop: StopFlag, peer_lost_periods: int = 3, signing_key: bytes | None = None,
                 state_from: tuple[str, int] | None = None, t0: float | None = None, allowance_s: float = 0.0):
        self.cfg, self.sock, self.control_to, self.records, self.stop = cfg, sock, control_to, records, stop
        self.capture = None                   # a channel.capture.LinkCapture of this node's two sides (--capture)
        plant_ss, basis, dac = build_plant_model(cfg)
        settings = control_settings(cfg)
        schedule = None
        if settings.method == "l2-truncated" and settings.truncation == "history":
            from ..loop import run
            schedule = run(cfg.replace(**{"control.method": "l1"})).groups   # as cosim.loop.run does
        self.controller = Controller(PeriodModel(plant_ss, dac), settings, reference_function(cfg),
                                     cfg["sim.seed"], truncation_schedule=schedule)
        self.draws_per_period = int(settings.method == "l1" or (settings.method == "l2-truncated"
                                                                 and schedule is None)) * settings.horizon
        self.horizon = settings.horizon
        self.trigger = None
        if cfg["channel.trigger"] == "event":         # send only on drift or run-out (cosim.control.trigger)
            from ..control.trigger import EventTrigger
            from ..model.delay import pre_arrival_map
            self.trigger = EventTrigger(self.controller.output_map(), pre_arrival_map(dac, cfg["channel.dropout"]),
                                        settings.horizon, cfg["channel.trigger_threshold"])
        self.kind = basis.kind
        self.codec = codec_config(cfg.section("channel"))
        self.signed = signing_key is not None
        self.tx = FrameCodec(*CONTROLLER_ID, signing_key=signing_key)
        self.Tw = basis.period / time_scale
        self.rx = Receiver(Expected("PLANT_STATE", SENSOR_ID, n_states=plant_ss.A.shape[0], source=state_from),
                           signing_key, replay_window=replay_window(self.Tw, allowance_s))
        self.t0 = t0
        self.peer_timeout_s = peer_lost_periods * self.Tw
        # a configured compute time c is emulated: θ[k] leaves c/s wall seconds after x[k] arrived
        compute = cfg["control.compute_s"]
        self.compute_wall_s = 0.0 if compute == "measured" else compute / time_scale
        self.sock.setblocking(False)

    def _newest_begun(self, now: float, last: tuple[int, float] | None) -> int:
        """The latest period whose state can be on the wire at wall time ``now`` (+1 for clock granularity):
        from the plant's clock origin t0 if known, else extrapolated from the last state answered."""
        periods = self.cfg["sim.periods"]
        if self.t0 is not None:
            k = int((now - self.t0) // self.Tw) + 1
        elif last is not None:
            k = last[0] + int((now - last[1]) // self.Tw) + 1
        else:
            k = periods - 1
        return min(k, periods - 1)

    def _skip_to(self, k: int, next_k: int) -> None:
        """Periods next_k..k−1 were never asked for: draw their samples so period k draws its own."""
        for i in range((k - next_k) * self.draws_per_period):
            if i % 256 == 0 and self.stop:
                return
            self.controller.draw_samples()

    def _answer(self, k: int, x: np.ndarray, t_rx: float, counts: dict[str, int], reported: int | None = None) -> None:
        """θ[k] = K(k, x[k]) (or the plan Θ[k]), encoded and sent; one record (an error in this period is
        recorded, not raised).  ``reported``: the plan the plant says it holds (event triggering)."""
        rec: dict[str, Any] = dict(k=k, t_rx=t_rx, x=vec(x))
        try:
            t0 = time.perf_counter_ns()
            if self.horizon > 1:
                sent = self.controller.plan(k, x)
                theta = sent[0]
                rec["plan"] = [vec(row) for row in sent]
            else:
                sent = theta = self.controller.step(k, x)
            if self.trigger is not None:
                rows = np.array([real_coordinates(r, self.kind) for r in np.atleast_2d(sent)])
                if self.trigger.decide(k, rows, reported):
                    self.trigger.remember(k, rows)
                else:
                    sent = None
                rec.update(trigger=self.trigger.last_reason if sent is not None else "held",
                           trigger_delta=self.trigger.last_delta)
            rec.update(controller_us=(time.perf_counter_ns() - t0) / 1e3, theta=vec(theta))
            theta_r = real_coordinates(theta, self.kind)
            rec.update(nonzeros=nonzeros(theta, self.cfg["metrics.nonzero_count"]),
                       groups=int(np.count_nonzero(group_sizes(theta_r, self.kind))))
        except Exception as err:                     # one bad period must not end the node
            counts["errors"] += 1
            rec.update(status="error", error=f"controller step: {err!r}", t_tx=time.monotonic(), n_frames=0)
            self.records.write(**rec)
            return
        if sent is None:                             # event-triggered: the plant plays on what it has
            rec.update(status="not_sent", t_tx=time.monotonic(), n_frames=0)
            self.records.write(**rec)
            return
        try:
            packet = encode(sent, self.kind, self.codec)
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
                if self.capture is not None:
                    self.capture.sent("control", time.time(), f, dst=self.control_to)
            rec.update(status="sent", t_tx=t_tx, n_frames=len(frames), frame_bytes=sum(map(len, frames)),
                       payload_bits=packet.data_bits, groups_sent=packet.n_support)
        self.records.write(**rec)

    def run(self) -> str:
        periods = self.cfg["sim.periods"]
        next_k, last_rx, peer_lost = 0, time.monotonic(), False
        last: tuple[int, float] | None = None         # (k, wall time) of the last state answered
        counts = dict.fromkeys(("states", "frames_sent", "send_errors", "errors"), 0)
        self.records.write(event="start", node="controller", pid=os.getpid(), t=time.monotonic(), t0=self.t0,
                           signed=self.signed)
        verdict, message = "ok", ""
        try:
            while not self.stop:
                now = time.monotonic()
                if next_k >= periods and now - last_rx > self.peer_timeout_s:
                    break                             # every period answered and the plant has gone quiet
                if not peer_lost and next_k > 0 and now - last_rx > self.peer_timeout_s:
                    peer_lost = True
                    self.records.write(event="peer_lost", after_k=next_k - 1, t=now)
                    print(f"cosim node controller: no state from the plant for {now - last_rx:.3g} s "
                          f"(last k={next_k - 1}); waiting", file=sys.stderr, flush=True)
                got: list[tuple[Any, float]] = []           # the latest sign of life from the plant

                def handle(data: bytes, source, t: float) -> bool:
                    self.rx.window(next_k, self._newest_begun(t, last))
                    out = self.rx.feed(data, source=source)
                    if self.capture is not None:
                        self.capture.received("state", time.time(), data, outcome_text(out.kind, out.reason),
                                              src=source)
                    if out.kind in SIGNS_OF_LIFE:
                        got[:] = [(out, t)]
                    return out.kind == "accepted" or bool(self.stop)

                drain(self.sock, now + POLL_S, handle)
                if not got:
                    continue
                out, t_rx = got[0]
                last_rx = t_rx
                if peer_lost:
                    peer_lost = False
                    self.records.write(event="peer_back", k=out.frame.k, t=last_rx)
                if out.kind != "accepted":
                    continue
                k = out.frame.k
                counts["states"] += 1
                self._skip_to(k, next_k)
                next_k = k + 1
                last = (k, t_rx)
                self._answer(k, out.value, t_rx, counts, out.frame.plan_first)
        except Exception as err:                      # outside a period: a bug — end with a record
            verdict, message = "failed", f"controller node error: {err!r}\n{traceback.format_exc()}"
        if verdict == "ok" and counts["errors"]:
            verdict, message = "degraded", f"{counts['errors']} periods failed in the controller step"
        if verdict == "ok" and self.stop and next_k < periods:
            verdict, message = "interrupted", f"stopped by {self.stop.reason} before period {next_k}"
        self.records.write(event="end", node="controller", verdict=verdict, message=message,
                           reason=self.stop.reason, answered_to=next_k, **counts, rx=self.rx.summary())
        return verdict
