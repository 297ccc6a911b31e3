"""The closed loop of the paper's Fig. 1, one period at a time.

    x[k] = S(plant)                 sensor: sample the state at t = kT
    θ[k] = K(k, x[k])               controller (ℓ1 FISTA, L2 or truncated L2)
    θ̂[k] = channel(k, θ[k])         what the plant side received (ideal: θ̂ = θ)
    u_k  = Ψ(θ̂[k])                 DAC
    y_k  = P(u_k) on [kT, (k+1)T)   plant: FMU or the exact LTI map

The nodes only exchange vectors (θ, θ̂, x) and the DAC's step program, so a network channel slots in
between controller and DAC without changing either.  Time on the wire is time at the plant: x[k]
reaches the controller at kT + σ_k, θ[k] leaves after the compute time c_k (``control.compute_s``),
and the actuator switches to θ̂[k] at the first knot at or after its arrival, playing the previous
command before it (``cosim.plant.actuator``).  The ideal channel has σ_k = 0, arrival at kT + c_k,
and with c_k = 0 (the default) the paper's loop exactly.  A run that diverges (‖x[k]‖ over the bound or
not finite) stops with verdict ``unstable``; a run whose plant fails stops with verdict ``failed``
and keeps every period completed before the failure.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .assemble import build_plant_model, control_settings, controller_model, make_channel, make_plant, reference_function
from .model.basis import Basis, real_coordinates
from .model.dac import Dac
from .config import Config
from .control.controller import ControlSettings, Controller, group_count
from .network.ideal import Channel
from .results import KEEP, Result, Timing
from .plant.errors import FmuError, UnfitModelError
from .control.diagnosis import l1_diagnosis
from .verdict import judge_run
from .plant.actuator import Actuator
from .model.metrics import PeriodError, nonzeros
from .model.reference import PeriodSamples


def diverged(k: int, x_next: np.ndarray, e: np.ndarray, bound: float) -> str | None:
    """Why period k ended the run as unstable, or None: the state not finite, the output not finite (named as
    such: a NaN or inf y with a finite state is the plant's output, not a diverging loop's state), or ‖x[k+1]‖
    over the bound.  The common case costs two dot products: x·x and e·e are finite exactly when every entry is
    (barring an overflow of the squares, which takes the full checks below), and ‖x‖ is √(x·x) as
    ``np.linalg.norm`` computes it, so the bound is compared to the same number."""
    sq, esq = float(x_next @ x_next), float(e @ e)
    if math.isfinite(sq) and math.isfinite(esq) and math.sqrt(sq) <= bound:
        return None
    if not np.all(np.isfinite(x_next)):
        return f"diverged in period k={k}: the state is no longer finite"
    if not np.all(np.isfinite(e)):
        bad = np.flatnonzero(~np.isfinite(e))
        return (f"the plant's output is not finite in period k={k} (y = {e[bad[0]]!r} at communication point "
                f"{bad[0]}, {bad.size} of {e.size} points) while the state is (‖x[{k + 1}]‖ = "
                f"{float(np.linalg.norm(x_next)):.3g}): the output equation itself fails")
    norm = float(np.linalg.norm(x_next))
    if norm > bound:
        return f"diverged in period k={k}: ‖x[{k + 1}]‖ = {norm:.3g} > sim.divergence_bound = {bound:g}"
    return None


@dataclass
class Setup:
    """Everything a run needs before its first period: made (and checked) before any file is written.
    It serves one run (``run`` closes the plant node)."""
    basis: Basis
    dac: Dac
    settings: ControlSettings
    reference: Callable[[np.ndarray], np.ndarray]
    model: Any
    truncation_schedule: list[int] | None
    plant: Any                        # the plant node, opened (its FMU instantiated and initialised)


def prepare(cfg: Config, truncation_schedule: list[int] | None = None,
            progress: Callable[[int, int], None] | None = None) -> Setup:
    """The plant model, the controller's model (identified and checked for an FMU) and the settings.

    Raises ``FmuSetupError`` (the FMU cannot be used as configured), ``FmuError`` (an FMI call failed
    while identifying) or ``UnfitModelError`` (the identified model is unfit to control with).
    ``progress(done, total)``: the identification's probe periods."""
    plant_ss, basis, dac = build_plant_model(cfg)
    settings = control_settings(cfg)
    if settings.method == "l2-truncated" and settings.truncation == "history" and truncation_schedule is None:
        truncation_schedule = run(cfg.replace(**{"control.method": "l1"})).groups
    model = controller_model(cfg, plant_ss, dac, lambda: make_plant(cfg, plant_ss, dac), progress)
    return Setup(basis, dac, settings, reference_function(cfg), model, truncation_schedule,
                 make_plant(cfg, plant_ss, dac))


#: what a loop's period generator waits for (``LoopProcess.periods``): the moment of a send (everything due
#: before it on a shared medium done first), the moment it collects what arrived, or the arrival of its
#: state (a time it is answered with: the deadline, or sooner when a frame reaches its state port)
SEND, COLLECT, AWAIT_STATE = "send", "collect", "await_state"


class LoopProcess:
    """One closed loop as a sequence of timed steps (``periods``), so that one driver runs it alone
    (``run``: ``cosim run``) and another interleaves many on one medium (``cosim.fleet``) with the same
    operations in the same order.  Times it yields are its own: offsets from t = 0 of its period k = 0."""

    def __init__(self, cfg: Config, setup: Setup, channel: Channel, result: Result,
                 on_period: Callable[[int, Result], None] | None = None,
                 progress: Callable[[int], None] | None = None):
        self.cfg, self.setup, self.channel, self.result = cfg, setup, channel, result
        self.on_period, self.progress = on_period, progress
        self.controller = Controller(setup.model, setup.settings, setup.reference, cfg["sim.seed"],
                                     truncation_schedule=setup.truncation_schedule)
        self.last_error_sq = 0.0                   # e_k² of the last period (try-once-discard's priority)
        self.x: np.ndarray | None = None            # the state of the period about to run (x_final at the end)

    def periods(self):
        """The loop, period by period; yields (SEND | COLLECT, t) and (AWAIT_STATE, deadline, port)."""
        cfg, setup, channel, result = self.cfg, self.setup, self.channel, self.result
        basis, dac, reference, plant = setup.basis, setup.dac, setup.reference, setup.plant
        controller = self.controller
        L, T = dac.steps_per_period, basis.period
        period_error = PeriodError(dac, setup.model.feedthrough)
        reference_knots = PeriodSamples(reference, T, dac.knot_times, periods=cfg["sim.periods"])   # r(kT + iτ)
        bound = cfg["sim.divergence_bound"]
        count = cfg["metrics.nonzero_count"]
        compute = cfg["control.compute_s"]
        actuator = Actuator(dac, cfg["channel.dropout"], basis.kind)
        horizon = cfg["control.horizon"]                # > 1: a plan per period (cosim.control.ppc)
        trigger = None
        if cfg["channel.trigger"] == "event":           # send only when the plant's continuation drifted
            from .control.trigger import EventTrigger
            from .model.delay import pre_arrival_map
            trigger = EventTrigger(controller.output_map(), pre_arrival_map(dac, cfg["channel.dropout"]), horizon,
                                   cfg["channel.trigger_threshold"])
        planned = horizon > 1 or trigger is not None    # the actuator's plan buffer (H = 1: today's rule)
        split = hasattr(channel, "sense_send")     # a network channel: its steps are timed
        x = plant.state()
        self.x = x
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(cfg["sim.periods"]):
                t_k = k * T
                report = actuator.plan_first if trigger is not None else None     # PLANT_STATE.plan_first
                if split:
                    yield SEND, t_k                                   # x[k] leaves the sensor at kT
                    channel.sense_send(k, x, report)
                    deadline = channel.sense_deadline(k)
                    until = yield AWAIT_STATE, deadline, channel.state_link      # alone: the deadline
                    while (sensed := channel.sense_collect(k, until)) is None:
                        until = yield AWAIT_STATE, deadline, channel.state_link
                else:
                    sensed = channel.sense(k, x, report)              # x[k] (or older) at kT + σ_k
                t0 = time.perf_counter_ns()
                if horizon > 1:
                    sent = controller.plan(k, sensed.x)               # Θ[k]; θ[k] = its first entry
                    theta = sent[0]
                else:
                    sent = theta = controller.step(k, sensed.x)
                if trigger is not None:
                    rows = np.array([real_coordinates(r, basis.kind) for r in np.atleast_2d(sent)])
                    if trigger.decide(k, rows, sensed.plan_first):
                        trigger.remember(k, rows)
                    else:
                        sent = None                                   # the plant plays on what it has
                    result.triggered.append((sent is not None, trigger.last_reason, trigger.last_delta))
                controller_us = (time.perf_counter_ns() - t0) / 1e3
                compute_s = controller_us * 1e-6 if compute == "measured" else compute
                send_s = sensed.at_s + compute_s
                if split:
                    if sent is not None and 0.0 <= send_s < T:        # else: not sent, or a compute overrun
                        yield SEND, t_k + send_s
                    channel.transfer_send(k, sent, send_s)
                    yield COLLECT, channel.transfer_deadline(k)
                    arrival = channel.transfer_collect(k)
                else:
                    arrival = channel.transfer(k, sent, send_s)       # sent at kT + σ_k + c_k
                if planned:
                    got = arrival.theta_hat
                    u = actuator.program_plan(k, None if got is None else np.atleast_2d(got), arrival.at_s)
                else:
                    u = actuator.program(arrival.theta_hat, arrival.at_s)
                controller.observe_delay(actuator.actuation_delay_s)
                trace = plant.advance(k, u)
                x_next = plant.state()
                e = trace.y - reference_knots(k)
                divergence = diverged(k, x_next, e, bound)
                if divergence:
                    result.verdict, result.message = "unstable", divergence
                    break
                result.add_vectors(theta, actuator.played, trace)
                result.timing.append(Timing(sensed.at_s, sensed.at_s + compute_s, arrival.at_s,
                                            actuator.actuation_delay_s))
                result.x.append(x)
                if planned:
                    result.plan_source.append(actuator.source)
                result.controller_us.append(controller_us)
                result.nonzeros.append(nonzeros(theta, count))
                result.groups.append(group_count(theta, basis.kind))
                self.last_error_sq = period_error(e, trace.u, trace.u_left, u.switch)
                result.error_sq.append(self.last_error_sq)
                x = x_next
                self.x = x
                if self.on_period:
                    self.on_period(k, result)
                if self.progress:
                    self.progress(k)


def drive_alone(steps) -> None:
    """Run a loop's steps with nothing beside it: every wait is answered with its own deadline."""
    try:
        request = next(steps)
        while True:
            request = steps.send(request[1] if request[0] == AWAIT_STATE else None)
    except StopIteration:
        pass


def finish(proc: LoopProcess, t_start: float, verdict_progress: Callable[[int, int], None] | None = None) -> Result:
    """The run's end: the plant closed, the verdict judged (``verdict_progress``: over the open loop's
    periods), the channel's report attached."""
    result, channel = proc.result, proc.channel
    result.x_final = proc.x
    if result.verdict == "ok" and result.periods:
        judge_run(result, verdict_progress, lambda: l1_diagnosis(proc.controller, result.periods, proc.x))
    result.wall_s = time.perf_counter() - t_start
    if hasattr(channel, "summary"):
        _attach_channel_report(result, channel, proc.setup.basis.period)
    if result.triggered:                   # event-triggered sending: what was sent and why
        attach_trigger_report(result)
    if result.plan_source:
        attach_plan_report(result)
    return result


def attach_plan_report(result: Result) -> None:
    """Which plan and entry played, per period (periods.csv), and the report line."""
    cols = result.extra.setdefault("period_columns", {})
    cols["plan_first"] = [None if s is None else s[0] for s in result.plan_source]
    cols["plan_entry"] = [None if s is None else s[1] for s in result.plan_source]
    p = result.plan_summary()
    buffered = ", ".join(f"{key[6:]}: {n}" for key, n in p["periods_by_entry"].items()
                         if key.startswith("entry_") and key != "entry_0")
    result.extra.setdefault("report_lines", []).append(
        f"plans               H = {p['horizon']}: {p['periods_by_entry'].get('entry_0', 0)} periods on their own "
        f"plan, {p['periods_on_buffered_plan']} on a buffered plan's entry" + (f" ({buffered})" if buffered else "")
        + f", {p['periods_plan_exhausted']} on channel.dropout (plan run out)")


def run(cfg: Config, channel: Channel | None = None, progress: Callable[[int], None] | None = None,
        on_period: Callable[[int, Result], None] | None = None,
        truncation_schedule: list[int] | None = None, setup: Setup | None = None,
        keep: str = "vectors", verdict_progress: Callable[[int, int], None] | None = None) -> Result:
    """One closed-loop run of ``cfg`` (from ``setup`` if it was prepared already).  ``progress(k)`` is
    called after each period, ``verdict_progress(done, total)`` over the verdict's open-loop periods.
    ``keep``: what the result holds per period (``Result``: scalars, vectors or traces)."""
    t_start = time.perf_counter()
    if keep not in KEEP:
        raise ValueError(f"keep = {keep!r}: expected one of {', '.join(KEEP)}")
    result = Result(config=cfg, keep=keep)
    if setup is None:
        try:
            setup = prepare(cfg, truncation_schedule)
        except (FmuError, UnfitModelError) as err:
            result.verdict, result.message = "failed", f"before the first period: {err}"
            result.wall_s = time.perf_counter() - t_start
            return result
    if getattr(setup.model, "report", None):
        result.extra["identification"] = setup.model.report
    plant = setup.plant
    if getattr(plant, "stepping", None):
        result.extra["plant_stepping"] = plant.stepping       # C or Python, and why (FmuPlant)
    try:
        proc = LoopProcess(cfg, setup, channel or make_channel(cfg), result, on_period, progress)
    except Exception:
        plant.close()
        raise
    try:
        drive_alone(proc.periods())
    except FmuError as err:
        result.verdict = "failed"
        result.message = str(err)
    finally:
        plant.close()
        attach_integration_report(result, plant)
    return finish(proc, t_start, verdict_progress)


def attach_integration_report(result: Result, plant) -> None:
    """How the run's Model Exchange integration went: the exponential knot steps taken and the intervals handed
    to CVODE (``cosim.plant.me_exponential``), and SUNDIALS' warnings counted by kind, once: in summary.json and
    a report line each (they never reach stderr: ``cosim.plant.cvode``)."""
    steps = getattr(plant, "me_steps", None)
    if steps:
        result.extra["me_steps"] = dict(steps)
        result.extra.setdefault("report_lines", []).append(
            f"ME steps            {steps['exponential']} knot intervals by exponential steps ({steps['jacobians']} "
            f"Jacobians), {steps['handed_to_cvode']} handovers to CVODE after a failed check")
    warned = getattr(plant, "solver_warnings", None)
    if not warned:
        return
    total = sum(warned.values())
    result.extra["solver_warnings"] = {"count": total, "by_kind": dict(warned)}
    top, n = max(warned.items(), key=lambda kv: kv[1])
    result.extra.setdefault("report_lines", []).append(
        f"CVODE               {total} warnings in the run ({n}× “{top}”" + (f", and {len(warned) - 1} other kinds"
                                                                            if len(warned) > 1 else "") + ")")


def attach_trigger_report(result: Result) -> None:
    sent = [s for s, _, _ in result.triggered]
    reasons: dict[str, int] = {}
    for s, why, _ in result.triggered:
        key = why if s else "held"
        reasons[key] = reasons.get(key, 0) + 1
    result.extra["trigger"] = {"threshold": result.config["channel.trigger_threshold"], "periods_sent": sum(sent),
                               "periods_not_sent": len(sent) - sum(sent), "by_reason": reasons}
    result.extra.setdefault("period_columns", {}).update(
        sent=[int(s) for s in sent], trigger_delta=[d for _, _, d in result.triggered])
    result.extra.setdefault("report_lines", []).append(
        f"trigger             event, threshold {result.config['channel.trigger_threshold']:g}: sent {sum(sent)} of "
        f"{len(sent)} periods (" + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) + ")")


def _attach_channel_report(result: Result, channel, period: float) -> None:
    """Channel accounting into the summary, the per-period table and the printed report."""
    s = channel.summary(period)
    result.extra["channel"] = s
    recs = channel.periods[:result.periods]
    result.extra["period_columns"] = {
        "payload_bits": [p.payload_bits for p in recs], "frame_bytes": [p.frame_bytes for p in recs],
        "wire_bits": [p.wire_bits for p in recs], "groups_sent": [p.n_sent for p in recs],
        "quant_error": [p.quant_error for p in recs], "status": [p.status for p in recs],
        "dropout": [int(p.dropout) for p in recs]}
    f = s["frames"]
    earlier = result.extra.get("report_lines", [])     # the plant's lines (ME steps, CVODE) come after the channel's
    result.extra["report_lines"] = [
        f"θ payload           {s['mean_payload_bits']:.1f} bits/period mean, {s['mean_frame_bytes']:.1f} "
        f"MAVLink bytes/period, {s['mean_wire_bits']:.0f} bits/period on the wire with IP/UDP headers",
        f"bit rate            {s['bit_rate_bps']:.1f} bit/s  (dense float32: {s['dense_float32_bits']} bits/period; "
        f"7-bit index + float32: {s['index_float32_pairs_bits']:.0f})",
        f"frames              sent {f['sent']} = delivered {f['delivered']} + late {f['late']} + lost {f['lost']}"
        f" + rejected {f['rejected']}; duplicates {f['duplicate']}; dropout periods {s['dropout_periods']}",
    ]
    if f["sent"] and f["late"] >= f["sent"] / 2:
        result.extra["report_lines"].append(
            f"hint                {f['late']} of {f['sent']} frames arrived after channel.deadline_s = "
            f"{s['deadline_s']:g} s: the link's serialisation and delay need more time; raise "
            "channel.deadline_s (up to T) or channel.rate_bps")
    result.extra["report_lines"] += earlier
