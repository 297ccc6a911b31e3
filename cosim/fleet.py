"""Many loops, one medium: a fleet of closed loops whose frames, both directions, cross one network.

A fleet spec is a TOML file::

    name = "three paper loops"
    [medium]                                # channel.medium: kind and its rules (channel/medium.py)
    kind = "shared_fifo"                    # or priority, tdma, round_robin, csma, try_once_discard, private
    rate_bps = 6000

    [[loop]]                                # one table per loop: a configuration of today's keys
    config = "paper"                        # a preset or a config file (relative to the spec's folder)
    set = {"plant.model" = "exact", "sim.seed" = 1}
    phase_s = 0.0                           # period k of this loop starts at phase_s + kT
    priority = 0                            # medium.kind = "priority", policy "static": lower goes first

``medium.kind = "private"`` gives every loop its own links from its ``channel.*`` keys: a fleet of one is
``cosim run`` of that loop, bit for bit.  On a shared medium the links are the medium's (its rate, delay,
jitter and loss), so a loop's own link keys (``channel.rate_bps``, ``channel.loss``, …) are refused; every
loop sends real frames (``channel.enabled`` is on).

The fleet advances in simulated time as a discrete-event simulation (``run``): every loop is a
``cosim.loop.LoopProcess``, whose steps — send x[k] at its kT, wait for its state, send θ[k], collect θ̂[k]
at its deadline, play the period — are resumed in the order of their times on the medium's clock (at equal
times: sends, then the medium's decisions, then collects), so the medium has every frame sent by t before it
decides anything at t, and a loop waiting for its state resumes at the instant the state arrives.  Loops with
different periods and phases interleave by their own times; nothing runs in lockstep.
"""
from __future__ import annotations

import heapq
import math
import time
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from channel.medium import KINDS, Medium, MediumConfig

from .assemble import make_channel
from .config import Config, ConfigError, PRESETS, resolve
from .loop import AWAIT_STATE, COLLECT, SEND, LoopProcess, finish, prepare, run as run_alone
from .plant.errors import FmuError, UnfitModelError
from .results import Result

#: the loop's link keys, which a shared medium replaces with its own
LINK_KEYS = ("rate_bps", "queue_bytes", "delay_s", "jitter_s", "loss", "burst", "loss_bad", "duplicate",
             "duplicate_delay_s", "reorder", "reorder_delay_s", "corrupt", "state_rate_bps", "state_delay_s",
             "state_loss")
MEDIUM_KEYS = {f.name for f in fields(MediumConfig)}
LOOP_ENTRIES = ("config", "set", "phase_s", "priority", "name")
#: the order of steps at one instant: sends, then the medium's decisions, then what collects
_ORDER = {SEND: 0, "decide": 1, COLLECT: 2, AWAIT_STATE: 2}


class FleetSpecError(ConfigError):
    """A fleet spec that cannot run as written (raised before any loop runs)."""


@dataclass
class LoopSpec:
    index: int
    name: str
    config: Config
    phase_s: float = 0.0
    priority: int | None = None


@dataclass
class FleetSpec:
    origin: str
    name: str
    medium: dict[str, Any]
    loops: list[LoopSpec]

    @property
    def shared(self) -> bool:
        return self.medium.get("kind", "shared_fifo") != "private"

    def medium_config(self) -> MediumConfig:
        m = {k: v for k, v in self.medium.items() if k != "kind" or v != "private"}
        for key in ("cycle", "priorities"):
            if key in m:
                m[key] = tuple(m[key])
        if self.medium.get("kind") == "priority" and "priorities" not in m and \
                any(lp.priority is not None for lp in self.loops):
            m["priorities"] = tuple(lp.priority if lp.priority is not None else lp.index for lp in self.loops)
        return MediumConfig(**m)


def _loop_error(origin: str, i: int, what: str) -> FleetSpecError:
    return FleetSpecError(f"{origin}: [[loop]] {i}: {what}")


def parse(data: dict[str, Any], origin: str = "<fleet>", folder: Path | None = None) -> FleetSpec:
    """A spec from its TOML tables; every loop's configuration resolved and checked (``FleetSpecError``)."""
    folder = folder or Path.cwd()
    unknown = sorted(set(data) - {"name", "medium", "loop"})
    if unknown:
        raise FleetSpecError(f"{origin}: unknown entries {unknown}; a fleet spec has name, [medium] and [[loop]]")
    medium = dict(data.get("medium", {}))
    kind = medium.get("kind", "shared_fifo")
    if kind not in (*KINDS, "private"):
        raise FleetSpecError(f"{origin}: medium.kind = {kind!r}: must be one of {', '.join((*KINDS, 'private'))}")
    bad = sorted(set(medium) - MEDIUM_KEYS)
    if bad:
        raise FleetSpecError(f"{origin}: unknown medium keys {bad}; known: {', '.join(sorted(MEDIUM_KEYS))}")
    loops_in = data.get("loop", [])
    if not isinstance(loops_in, list) or not loops_in:
        raise FleetSpecError(f"{origin}: no [[loop]] tables: a fleet needs at least one loop")
    loops = []
    for i, entry in enumerate(loops_in):
        if not isinstance(entry, dict):
            raise _loop_error(origin, i, "must be a table")
        extra = sorted(set(entry) - set(LOOP_ENTRIES))
        if extra:
            raise _loop_error(origin, i, f"unknown entries {extra}; a loop has {', '.join(LOOP_ENTRIES)}")
        source = entry.get("config", "paper")
        if source not in PRESETS and not Path(source).is_absolute():
            candidate = folder / source
            source = str(candidate) if candidate.exists() else source
        overrides = dict(entry.get("set", {}))
        if kind != "private":
            own = sorted(k for k in overrides if k.startswith("channel.") and k.split(".", 1)[1] in LINK_KEYS)
            if own:
                raise _loop_error(origin, i, f"{own[0]} = {overrides[own[0]]!r}: on a shared medium the links are "
                                  f"the medium's; set medium.{own[0].split('.', 1)[1].replace('state_', '')} "
                                  "in [medium] instead (or medium.kind = \"private\")")
        overrides["channel.enabled"] = True
        try:
            cfg = resolve(source, overrides=overrides)
        except ConfigError as err:
            raise _loop_error(origin, i, str(err)) from None
        phase = entry.get("phase_s", 0.0)
        if isinstance(phase, bool) or not isinstance(phase, (int, float)) or not (math.isfinite(phase) and phase >= 0):
            raise _loop_error(origin, i, f"phase_s = {phase!r}: must be a number of seconds >= 0")
        prio = entry.get("priority")
        if prio is not None and (isinstance(prio, bool) or not isinstance(prio, int)):
            raise _loop_error(origin, i, f"priority = {prio!r}: must be an integer (lower goes first)")
        loops.append(LoopSpec(i, str(entry.get("name", f"loop{i}")), cfg, float(phase), prio))
    spec = FleetSpec(origin, str(data.get("name", Path(origin).stem)), medium, loops)
    if spec.shared:
        try:
            spec.medium_config().check(len(loops))
        except (TypeError, ValueError) as err:
            raise FleetSpecError(f"{origin}: {err}") from None
    return spec


def read_spec(path: str | Path) -> FleetSpec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FleetSpecError(f"{path}: no such fleet spec") from None
    except tomllib.TOMLDecodeError as err:
        raise FleetSpecError(f"{path}: not valid TOML: {err}") from None
    return parse(data, str(path), path.parent)


@dataclass
class FleetResult:
    spec: FleetSpec
    results: list[Result]
    alone: list[Result] = field(default_factory=list)      # each loop alone on an ideal link
    medium: Medium | None = None
    wall_s: float = 0.0

    @property
    def relative_rms(self) -> list[float]:
        return [r.rms / a.rms if a.rms else math.nan for r, a in zip(self.results, self.alone)]

    @property
    def jain(self) -> float:
        """Jain's fairness index over the loops' relative RMS: (Σx)² / (n Σx²); 1 = all alike."""
        x = np.array(self.relative_rms, dtype=float)
        return float(x.sum() ** 2 / (x.size * (x * x).sum())) if x.size and np.all(np.isfinite(x)) else math.nan

    def utilisation(self) -> float | None:
        if self.medium is None:
            return None
        end = max(lp.phase_s + r.periods * lp.config["sim.period"] for lp, r in zip(self.spec.loops, self.results))
        return self.medium.utilisation(end)


class _Scheduler:
    """The fleet's event loop (module docstring)."""

    def __init__(self, procs: list[LoopProcess], phases: list[float], medium: Medium | None):
        self.procs, self.phases, self.medium = procs, phases, medium
        self.steps = [p.periods() for p in procs]
        self.heap: list[tuple[float, int, int, int, float, int]] = []  # (t, order, seq, loop, t_local, version)
        self.version = [0] * len(procs)
        self.awaiting: dict[int, tuple[float, Any, float]] = {}   # loop → (deadline, port, wake pushed)
        self.seq = 0

    def _push(self, i: int, kind: str, t_local: float) -> None:
        self.version[i] += 1
        self.seq += 1
        heapq.heappush(self.heap, (self.phases[i] + t_local, _ORDER[kind], self.seq, i, t_local, self.version[i]))

    def _request(self, i: int, request) -> None:
        kind, t = request[0], request[1]
        if kind == AWAIT_STATE:
            port = request[2]
            nxt = port.next_event_time()
            wake = t if nxt is None else min(t, nxt)
            self.awaiting[i] = (t, port, wake)
            self._push(i, kind, wake)
        else:
            self.awaiting.pop(i, None)
            self._push(i, kind, t)

    def _resume(self, i: int, value) -> None:
        proc = self.procs[i]
        for port in (getattr(proc.channel, "link", None), getattr(proc.channel, "state_link", None)):
            if port is not None and hasattr(port, "error"):
                port.error = proc.last_error_sq
        try:
            self._request(i, self.steps[i].send(value))
        except StopIteration:
            self.awaiting.pop(i, None)
        except FmuError as err:                           # this loop failed at its period; the others go on
            proc.result.verdict, proc.result.message = "failed", str(err)
            self.awaiting.pop(i, None)

    def _rewake(self) -> None:
        """After the medium decided: a waiting loop whose state now arrives sooner wakes then."""
        for i, (deadline, port, wake) in list(self.awaiting.items()):
            nxt = port.next_event_time()
            if nxt is not None and nxt < wake:
                self.awaiting[i] = (deadline, port, nxt)
                self._push(i, AWAIT_STATE, nxt)

    def run(self) -> None:
        for i, steps in enumerate(self.steps):
            try:
                self._request(i, next(steps))
            except StopIteration:
                pass
            except FmuError as err:
                self.procs[i].result.verdict, self.procs[i].result.message = "failed", str(err)
        while self.heap:
            t, order, _, i, t_local, version = self.heap[0]
            if self.medium is not None:
                td = self.medium.next_decision_time()
                if td is not None and (td, 1) < (t, order):
                    self.medium.advance(td)
                    self._rewake()
                    continue
            heapq.heappop(self.heap)
            if version != self.version[i]:
                continue                                  # superseded by a sooner wake
            waiting = self.awaiting.pop(i, None)
            self._resume(i, t_local if waiting is not None else None)


def run(spec: FleetSpec, progress: Callable[[int, int], None] | None = None, alone: bool = True,
        keep: str = "scalars", hook: Callable[[LoopSpec, Any], Callable[[int, Result], None]] | None = None
        ) -> FleetResult:
    """Run every loop of ``spec`` on its medium (module docstring); ``alone``: also each loop by itself on
    an ideal link, the reference of its relative RMS.  ``progress(done, total)`` counts loop periods;
    ``hook(loop, channel)`` gives a loop's ``on_period(k, result)`` (``cosim.record.fleet.FleetRecorder.hook``)."""
    t_start = time.perf_counter()
    medium = Medium(spec.medium_config(), len(spec.loops)) if spec.shared else None
    procs, results, setups = [], [], []
    total = sum(lp.config["sim.periods"] for lp in spec.loops)
    done = [0]

    def tick(_k):
        done[0] += 1
        if progress:
            progress(done[0], total)
    try:
        for lp in spec.loops:
            cfg = lp.config
            result = Result(config=cfg, keep=keep)
            try:
                setup = prepare(cfg)
            except (FmuError, UnfitModelError) as err:
                raise FleetSpecError(f"{spec.origin}: [[loop]] {lp.index}: before the first period: {err}") from None
            setups.append(setup)
            channel = make_channel(cfg)
            if medium is not None:
                channel.link = medium.port(lp.index, "control", lp.phase_s)
                channel.state_link = medium.port(lp.index, "state", lp.phase_s)
                channel.link.deadline_s, channel.state_link.deadline_s = channel.deadline_s, channel.state_deadline_s
            procs.append(LoopProcess(cfg, setup, channel, result, on_period=hook(lp, channel) if hook else None,
                                     progress=tick))
            results.append(result)
        _Scheduler(procs, [lp.phase_s for lp in spec.loops], medium).run()
    finally:
        for s in setups:
            s.plant.close()
    out = FleetResult(spec, [finish(p, t_start) for p in procs], medium=medium)
    if alone:
        out.alone = [run_alone(lp.config, keep="scalars") for lp in spec.loops]
    out.wall_s = time.perf_counter() - t_start
    return out


def loop_rows(fr: FleetResult) -> list[dict[str, Any]]:
    """One row per loop: what it is, how it tracked, what its frames met."""
    rows = []
    timeline = fr.medium.timeline() if fr.medium is not None else []
    for lp, r, rel in zip(fr.spec.loops, fr.results, fr.relative_rms or [math.nan] * len(fr.results)):
        # a loop run here has its channel's accounts; a HIL loop (cosim.hil.fleet) its nodes' frame accounts
        frames = r.extra.get("channel", {}).get("frames") or r.extra.get("hil", {}).get("frames", {})
        delays = [t[3] for t in r.timing if t[3] is not None]
        mine = [f for f in timeline if f.station == lp.index]
        rows.append({
            "loop": lp.index, "name": lp.name, "method": lp.config["control.method"],
            "period_s": lp.config["sim.period"], "phase_s": lp.phase_s, "verdict": r.verdict, "rms": r.rms,
            "rms_alone": fr.alone[lp.index].rms if fr.alone else math.nan, "relative_rms": rel,
            "periods": r.periods, "sent": frames.get("sent"), "delivered": frames.get("delivered"),
            "late": frames.get("late"), "lost": frames.get("lost"), "rejected": frames.get("rejected"),
            "collided": sum(1 for f in mine if f.collisions),
            "discarded": sum(1 for f in mine if f.cause == "discarded"),
            "dropout_periods": r.extra.get("channel", {}).get("dropout_periods"),
            **{f"delay_p{q}_s": (float(np.percentile(delays, q)) if delays else math.nan) for q in (50, 95, 99)},
            "mean_wire_bits": r.extra.get("channel", {}).get("mean_wire_bits"),
        })
    return rows


def summary(fr: FleetResult) -> dict[str, Any]:
    rows = loop_rows(fr)
    rel = [row["relative_rms"] for row in rows]
    finite = [v for v in rel if math.isfinite(v)]
    return {"name": fr.spec.name, "medium": {**fr.spec.medium, "kind": fr.spec.medium.get("kind", "shared_fifo")},
            "loops": rows, "utilisation": fr.utilisation(),
            "worst_relative_rms": max(finite) if finite else None,
            "mean_relative_rms": float(np.mean(finite)) if finite else None,
            "jain_fairness": fr.jain, "verdicts": {v: sum(r["verdict"] == v for r in rows) for v in
                                                   sorted({r["verdict"] for r in rows})},
            "wall_s": fr.wall_s}


def report_lines(s: dict[str, Any]) -> list[str]:
    """What ``cosim fleet`` prints of a ``summary``: the medium, a line per loop, the fleet's figures."""
    m = s["medium"]
    rate = m.get("rate_bps")
    util = s["utilisation"]
    head = (f"cosim fleet {s['name']}: {len(s['loops'])} loops on {m['kind']}"
            + (f" at {rate:g} bit/s" if rate else "") + (f", utilisation {util:.1%}" if util is not None else ""))
    width = max(4, *(len(r["name"]) for r in s["loops"]))
    lines = [head, f"  {'loop':<{width}}  method        verdict   RMS         alone       ×alone  "
                   "frames sent/delivered/late/lost  delay p95"]
    for r in s["loops"]:
        frames = f"{r['sent']}/{r['delivered']}/{r['late']}/{r['lost']}"
        d95 = r["delay_p95_s"]
        lines.append(f"  {r['name']:<{width}}  {r['method']:<12}  {r['verdict']:<8}  {r['rms']:<10.6g}  "
                     f"{r['rms_alone']:<10.6g}  {r['relative_rms']:>6.3f}  {frames:<31}  "
                     + ("-" if math.isnan(d95) else f"{d95:.4g} s"))
    if s["worst_relative_rms"] is not None:
        lines.append(f"  worst loop {s['worst_relative_rms']:.3f}× its RMS alone, mean {s['mean_relative_rms']:.3f}×, "
                     f"Jain's fairness {s['jain_fairness']:.3f}")
    return lines
