"""A fleet's recording (``cosim fleet SPEC --out DIR`` writes ``DIR/fleet.rrd``): one rerun file with an
entity tree per loop and the shared medium's timeline.

Usage (the fleet's per-loop ``hook``, see ``cosim.fleet.run``)::

    with FleetRecorder(out / "fleet.rrd", spec) as rec:
        fr = cosim.fleet.run(spec, hook=rec.hook)
        rec.finish(fr)

or, for a fleet that ran as separate processes, ``replay(fr, out / "fleet.rrd")``.

Every loop is recorded by its own ``cosim.record.recorder.Recorder`` — the same content as a single run
(``signals``, ``coefficients``, ``metrics``, ``link``, ``run``) — under ``loops/<label>/`` (the loop's name
with characters other than letters, digits, ``_`` and ``-`` replaced by ``_``; ``_<index>`` appended where
two loops' labels would meet).  All of them share one sink (one writer process), so the fleet's file is
written beside the run as a single run's is.  Times are on the fleet's clock: ``sim_time`` = the medium's
time, where loop i's period k starts at phase_i + kT_i; the ``period`` timeline is each loop's own k.

Medium content (on a shared medium; timeline ``sim_time``):

========================  ==========================================================================
``medium/lanes/<label>``   a lane per loop: n − 1 − i while idle, n − 1 − i + 0.8 from a frame's first bit
                           to its last (a tdma frame's span includes the other loops' slots in between)
``medium/delay/<label>``   per frame, at its send time: arrival − sent (s); frames that never arrived have none
``medium/collisions``      a cross at (t, lane + 0.4) for every collision a frame met (csma)
``medium/discarded``       (t_sent, lane + 0.4) for every frame the medium discarded (try_once_discard)
``medium/frames``          TextLog, a line per frame: loop, direction, bytes, times, fate and cause
``fleet/spec``             static: the spec as written
``fleet/summary``          static (on finish): the fleet's summary (utilisation, relative RMS, fairness)
``fleet/log``              TextLog: start, and the end or why the fleet stopped
========================  ==========================================================================

A fleet that stops half-way (an exception; use the recorder as a context manager) keeps every period its
loops completed: each loop's recorder sends what it buffered and the file is closed.
"""
from __future__ import annotations

import json
import re
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .metadata import jsonable, recording_head
from .recorder import Recorder


def labels(names: list[str]) -> list[str]:
    """Entity-path labels for loop names: unsafe characters to ``_``, ``_<index>`` where two would meet."""
    out, seen = [], set()
    for i, name in enumerate(names):
        label = re.sub(r"[^A-Za-z0-9_-]", "_", name) or f"loop{i}"
        if label in seen:
            label = f"{label}_{i}"
        seen.add(label)
        out.append(label)
    return out


class Scope:
    """A loop's view of the fleet's shared sink: every call lands under ``scope``; ``close`` closes nothing
    (the fleet closes the file)."""

    def __init__(self, sink: Any, scope: str) -> None:
        self._sink, self.scope = sink, scope

    def __getattr__(self, name: str) -> Callable[..., None]:
        if name not in ("signals", "scalars", "bars", "text", "point", "document"):
            raise AttributeError(name)
        call = getattr(self._sink, name)
        return lambda *args, **kw: call(*args, scope=self.scope, **kw)

    def flush(self, blocking: bool = False) -> None:
        self._sink.flush(blocking)

    def status(self) -> dict[str, Any]:
        return self._sink.status()

    def close(self) -> None:
        pass


class FleetRecorder:
    """Streams a fleet into ``path`` (see the module docstring).  ``process``: through a writer process
    (default) or in this one; ``flush_every``: each loop's batch size in periods."""

    def __init__(self, path: str | Path, spec: Any, process: bool = True, strict: bool = False,
                 flush_every: int = 50, application_id: str = "cosim-ncs") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.spec, self.flush_every = spec, flush_every
        self.recording_id = uuid.uuid4().hex
        self.labels = labels([lp.name for lp in spec.loops])
        self.scopes = [f"loops/{label}" for label in self.labels]
        loops = [{**recording_head(lp.config, self.recording_id), "scope": scope, "label": label,
                  "phase_s": lp.phase_s} for lp, scope, label in zip(spec.loops, self.scopes, self.labels)]
        origin = Path(spec.origin)
        head = {"T": max(lp["T"] for lp in loops), "name": f"fleet {spec.name}", "loops": loops,
                "spec_text": origin.read_text() if origin.is_file() else json.dumps(jsonable(
                    {"medium": spec.medium, "loops": [lp.name for lp in spec.loops]}), indent=1)}
        if process:
            from .writer import ProcessSink
            self.sink = ProcessSink(self.path, head, self.recording_id, strict=strict, application_id=application_id)
        else:
            from .sink import RerunSink
            self.sink = RerunSink(self.path, head, self.recording_id, strict=strict, application_id=application_id)
        self.recorders: dict[int, Recorder] = {}
        self._closed = False
        kind = spec.medium.get("kind", "shared_fifo")
        self.sink.text("fleet/log", 0, f"fleet started: {len(spec.loops)} loops on {kind}", "INFO")

    def hook(self, loop: Any, channel: Any) -> Callable[[int, Any], None]:
        """The ``on_period`` of ``loop`` (a ``cosim.fleet.LoopSpec``), whose frames cross ``channel``."""
        rec = Recorder(self.path, loop.config, channel=channel, flush_every=self.flush_every,
                       recording_id=self.recording_id, sink=Scope(self.sink, self.scopes[loop.index]))
        self.recorders[loop.index] = rec
        return rec.period

    def finish(self, fr: Any) -> None:
        """Every loop's summary and remaining events, the medium's timeline, the fleet's summary; closes the file."""
        from ..fleet import summary
        try:
            for lp, result in zip(self.spec.loops, fr.results):
                rec = self.recorders.get(lp.index)
                if rec is not None:
                    rec.finish(result)
            if fr.medium is not None:
                self.sink.medium(*medium_columns(fr.medium.timeline(), self.labels))
            s = summary(fr)
            self.sink.document("fleet/summary", summary_markdown(s))
            verdicts = ", ".join(f"{n} {v}" for v, n in s["verdicts"].items())
            self.sink.text("fleet/log", 0, f"fleet ended: {verdicts}", "INFO" if set(s["verdicts"]) == {"ok"}
                           else "WARN", t_s=max((lp.phase_s + r.periods * lp.config["sim.period"]
                                                 for lp, r in zip(self.spec.loops, fr.results)), default=0.0))
        finally:
            self.close()

    def close(self) -> None:
        """Send what every loop buffered and close the file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            for rec in self.recorders.values():
                rec.close()
        finally:
            self.sink.close()

    def __enter__(self) -> "FleetRecorder":
        return self

    def stopped(self, exc: BaseException) -> None:
        """Say in ``fleet/log`` why the fleet stopped (before ``close``)."""
        if not self._closed:
            try:
                self.sink.text("fleet/log", 0, f"fleet stopped: {type(exc).__name__}: {exc}", "ERROR")
            except Exception:
                pass

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None:
            self.stopped(exc)
        self.close()


def replay(fr: Any, path: str | Path, **kw: Any) -> None:
    """The recording of a fleet that ran elsewhere (``cosim hil --fleet``: the nodes' records assembled into
    ``fr``), period by period, as ``cosim fleet`` records it live."""
    with FleetRecorder(path, fr.spec, **kw) as rec:
        for lp, result in zip(fr.spec.loops, fr.results):
            on_period = rec.hook(lp, None)
            for k in range(result.periods):
                on_period(k, result)
        rec.finish(fr)


def medium_columns(timeline: list, labels: list[str]) -> tuple:
    """``RerunSink.medium``'s arguments from a medium's timeline (``channel.medium.FrameTimeline`` rows)."""
    n = len(labels)
    spans: dict[int, list[tuple[float, float]]] = {i: [] for i in range(n)}
    delays: dict[int, list[tuple[float, float]]] = {i: [] for i in range(n)}
    coll_t, coll_v, disc_t, disc_v, log_t, texts, levels = [], [], [], [], [], [], []
    for f in timeline:
        base = n - 1 - f.station
        if f.t_start is not None:
            spans[f.station].append((f.t_start, f.t_end))
        if f.t_arrival is not None:
            delays[f.station].append((f.t_sent, f.t_arrival - f.t_sent))
        for t in f.collisions:
            coll_t.append(t)
            coll_v.append(base + 0.4)
        if f.cause == "discarded":
            disc_t.append(f.t_sent)
            disc_v.append(base + 0.4)
        wire = "" if f.t_start is None else f", on the medium {f.t_start:.6f}–{f.t_end:.6f} s"
        came = "" if f.t_arrival is None else f", arrived {f.t_arrival:.6f} s"
        why = f" ({f.cause})" if f.cause else ""
        coll = f", {len(f.collisions)} collision(s)" if f.collisions else ""
        log_t.append(f.t_sent)
        texts.append(f"{labels[f.station]} {f.port} frame {f.id}: {f.wire_bytes} B sent {f.t_sent:.6f} s{wire}"
                     f"{came}{coll} — {f.fate}{why}")
        levels.append("INFO" if f.fate == "delivered" else "WARN")
    lanes = {}
    for i, label in enumerate(labels):
        base = n - 1 - i
        t, v = [0.0], [float(base)]
        for s, e in sorted(spans[i]):
            t += [s, s, e, e]
            v += [base, base + 0.8, base + 0.8, base]
        lanes[label] = (np.array(t), np.array(v))
    order = np.argsort(log_t, kind="stable")
    return (lanes,
            {labels[i]: (np.array([d[0] for d in ds]), np.array([d[1] for d in ds])) for i, ds in delays.items()},
            (np.array(coll_t), np.array(coll_v)), (np.array(disc_t), np.array(disc_v)),
            (np.array(log_t)[order], [texts[j] for j in order], [levels[j] for j in order]))


def summary_markdown(s: dict[str, Any]) -> str:
    """The fleet's summary as markdown: its figures, a table of its loops, the JSON."""
    from ..fleet import report_lines
    lines = [f"# fleet {s['name']}", "", "```", *report_lines(s), "```", "",
             "```json", json.dumps(jsonable(s), indent=1, ensure_ascii=False), "```"]
    return "\n".join(lines)
