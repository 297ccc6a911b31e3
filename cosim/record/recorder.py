"""Stream a run into a rerun recording (``run.rrd``) that explains itself.

Usage (the loop's ``on_period`` hook)::

    channel = cosim.assemble.make_channel(cfg)        # optional: lets the recorder see link events live
    rec = Recorder(out / "run.rrd", cfg, channel=channel)
    result = cosim.loop.run(cfg, channel=channel, on_period=rec.period)
    rec.finish(result, channel)

The recorder is the run's side: it takes each period from the result, keeps the link events whose frames
are still in flight, and hands batches of plain arrays to a sink every ``flush_every`` periods and on
finish/close.  The sink holds the file: by default a writer process (``cosim.record.writer``: rerun is
imported and the chunks are encoded there, on another core, and the run's process never imports rerun),
or ``process=False``: ``cosim.record.sink.RerunSink`` in this process.  The file is opened at
construction with the layout of ``cosim.record.blueprint.blueprint`` stored in it, so ``rerun run.rrd``
opens on it.  A run that stops half-way — verdict ``unstable``/``failed``, or an exception (use the
recorder as a context manager) — leaves a readable file with every completed period; a run process
killed outright loses at most the last ``flush_every`` periods, and the writer process still closes the
file (in-process, the file then has no footer, which ``cosim.record.readback.read_back`` reports).

Resolution (``record.points_per_period``, default 400): the signals are logged at every s-th
communication point, s = ⌊L / points⌋ (and at i = L), i.e. 401 of the 801 points at the paper's L = 800;
``0`` logs all L + 1.  ``decimation_error`` measures what a stride loses: the largest distance between a
signal and the straight lines through its logged points, relative to the signal's range.

Content (entity paths; timelines ``sim_time`` = simulated seconds, ``period`` = k):

=============================  =====================  ===============================================
``signals/y``, ``/r``,         sim_time               y, r, u, e = y − r on the communication points
``/u``, ``/e``                                        t = (kL + i)·T/L, i = 0, s, 2s, .., L of every period
                                                      (one ``send_columns`` per entity per batch of periods;
                                                      i = L of period k and i = 0 of k+1 share a time)
``signals/events``             sim_time               marker at (kT, y(kT)) for every link event
``signals/switch``             sim_time               marker at (kT + d_k, u) where a delayed θ̂[k] took over
``coefficients/theta``,        period + sim_time=kT   bar charts: |θ_m| over m = −M..M (complex basis)
``coefficients/theta_hat``                            or the real coefficients over positions 0..N−1
``metrics/nonzeros``,          period + sim_time=kT   ‖θ[k]‖₀ (``metrics.nonzero_count``), nonzero
``/groups``, ``/error_db``,                           groups, ‖e_k‖₂ in dB, controller time per period
``/controller_us``, ``/actuation_delay_s``          ... and the actuation delay d_k (θ̂[k] arrived periods)
``metrics/plan_entry``         period + sim_time=kT   with plans (control.horizon > 1): the entry of the plan
                                                      that played (0: the new plan, −1: the dropout rule)
``link/frame_bytes``,          period + sim_time=kT   MAVLink bytes, bits on the wire, payload bits per
``/wire_bits``,                                       period (only with a network channel)
``/payload_bits``
``link/events``                period + sim_time=kT   TextLog: dropout periods, late/lost/rejected frames,
                                                      delayed switches
``run/config``                 static                 TextDocument: the resolved config as TOML
``run/metadata``               static                 TextDocument: seed, versions, source, recording id
``run/summary``                static                 TextDocument (on finish): verdict + summary
``run/log``                    period + sim_time      TextLog: start and the verdict
=============================  =====================  ===============================================

Cost: every batch is one ``send_columns`` per entity (signals, per-period scalars, and the bar charts,
whose TensorData column is built by hand because the SDK's ``BarChart`` converter refuses batches;
per-period ``rr.log`` is the fallback).  Only link events and the run log use ``rr.log``; the styles
(colours, names, markers, the bars' abscissa) are logged once, static, when the file is opened.
``flush_every=1`` gives one call per entity per period, at several times the cost.  In the run's process a
period costs a copy of its logged y and u into the batch's rows and a comparison for u's jumps (≈ 10 µs on
the paper run); r = r(t) and e = y − r are computed by the sink, in the writer's process, from the
recording's head.  ``overhead_s`` is the time the run's process spent in the recorder.
"""
from __future__ import annotations

import json
import math
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from .metadata import jsonable, recording_head
from ..model.metrics import to_db

BAD_FATES = ("late", "lost", "rejected")


def signal_indices(L: int, points: int) -> np.ndarray:
    """The communication points i of a period that are logged: every s-th, s = ⌊L / points⌋, and i = L."""
    stride = 1 if points <= 0 else max(1, L // points)
    return np.unique(np.r_[np.arange(0, L + 1, stride), L])


def decimation_error(signal: np.ndarray, t: np.ndarray, idx: np.ndarray) -> float:
    """max |signal − the polyline through (t[idx], signal[idx])| / range(signal): what the viewer loses."""
    span = float(np.ptp(signal))
    return float(np.max(np.abs(np.interp(t, t[idx], signal[idx]) - signal))) / span if span > 0 else 0.0


class Recorder:
    """Streams one run into ``path`` (see the module docstring for the content).

    ``strict=True`` turns rerun's strict mode on for the writer (bad calls raise instead of warning and
    dropping data).  ``channel`` (or the ``channel`` argument of :meth:`period`) is the run's channel; with
    a ``NetworkChannel`` the link metrics and events are logged as the periods complete, otherwise
    :meth:`finish` logs them from the result.  ``process``: write through a writer process (default) or
    in this one.  ``sink``: write into a sink the caller holds instead of opening ``path`` (a fleet's
    loop: ``cosim.record.fleet.Scope``); closing the recorder then closes only what the sink's ``close``
    does.
    """

    def __init__(self, path: str | Path, cfg: Config, application_id: str = "cosim-ncs", strict: bool = False,
                 channel: Any = None, flush_every: int = 50, recording_id: str | None = None,
                 process: bool = True, sink: Any = None) -> None:
        t0 = time.perf_counter()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.channel = channel
        self.flush_every = max(1, int(flush_every))
        self.T = float(cfg["sim.period"])
        self.L = int(cfg["sim.steps_per_period"])
        self.kind = cfg["basis.kind"]
        self.signal_idx = signal_indices(self.L, int(cfg["record.points_per_period"]))
        self._t_offsets = self.signal_idx * (self.T / self.L)
        stride = int(self.signal_idx[1] - self.signal_idx[0]) if len(self.signal_idx) > 1 else 1
        #: the logged points as a slice where they are one (every s-th and i = L: L divisible by s), else indices
        self._pick = slice(0, self.L + 1, stride) \
            if np.array_equal(self.signal_idx, np.arange(0, self.L + 1, stride)) else self.signal_idx
        self.recording_id = recording_id or uuid.uuid4().hex
        head = recording_head(cfg, self.recording_id)
        if sink is not None:
            self.sink = sink
        elif process:
            from .writer import ProcessSink
            self.sink = ProcessSink(self.path, head, self.recording_id, strict=strict, application_id=application_id)
        else:
            from .sink import RerunSink
            self.sink = RerunSink(self.path, head, self.recording_id, strict=strict, application_id=application_id)
        self._closed = False
        self._finished = False
        self._buf: dict[str, list[tuple[int, float]]] = {}
        self._metrics: list[tuple] = []                       # (k, ‖θ‖₀, groups, ‖e‖², µs, d_k) per period
        self._rows_k: list[int] = []                         # the buffered periods, and per period a row of
        self._rows: dict[str, np.ndarray] = {}               # the logged y and u, and the bars (``_row``)
        self._left: list[tuple[np.ndarray, np.ndarray]] = []  # (times, u's left limits) where they differ from u
        self._y0: list[float] = []        # y(kT) per period: where a link event's marker sits
        self._buffered_periods = 0
        self._last_k = -1
        self._link_seen = 0               # channel.periods already logged
        self._watch: list[Any] = []       # FrameRecords whose fate is still pending
        self.n_events = 0
        self._start_texts()
        self.overhead_s = time.perf_counter() - t0

    @property
    def bulk_bars(self) -> bool:
        """The bar charts went in as bulk columns (known once the file is closed, for a writer process)."""
        return bool(self.sink.status().get("bulk_bars", False))

    def _start_texts(self) -> None:
        ch = self.cfg.section("channel")
        link = ("ideal channel (θ̂ = θ, no frames)" if not ch.get("enabled") else
                "network channel: " + ", ".join(f"{k}={ch[k]}" for k in ("rate_bps", "delay_s", "loss", "deadline_s",
                                                                        "dropout", "index_coding", "value_coding")
                                                if k in ch))
        self.sink.text("link/events", 0, f"link: {link}", "INFO")
        self.sink.text("run/log", 0, f"run started: {self.cfg['sim.periods']} periods of T = {self.T:g} s, plant "
                                     f"{self.cfg['plant.model']}, method {self.cfg['control.method']}", "INFO")

    # -- helpers
    def _push(self, path: str, k: int, value: float) -> None:
        self._buf.setdefault(path, []).append((int(k), float(value)))

    def _send_buffer(self) -> None:
        if self._rows_k:
            n, rows = len(self._rows_k), self._rows
            ks = np.array(self._rows_k, dtype=np.int64)
            t = (ks[:, None] * self.T + self._t_offsets).ravel()
            left = (np.concatenate([p[0] for p in self._left]), np.concatenate([p[1] for p in self._left])) \
                if self._left else None
            # r = None: the sink computes r(t); the rows go as they are, and the next batch gets new ones
            self.sink.signals(t, rows["y"][:n].ravel(), None, rows["u"][:n].ravel(), left=left)
            for name in ("theta", "theta_hat"):
                self.sink.bars(f"coefficients/{name}", ks, rows[name][:n])
            self._rows_k, self._rows, self._left = [], {}, []
        if self._metrics:                 # the per-period metrics, one column each (NaN: not in that period)
            m = np.array(self._metrics, dtype=np.float64)
            ks = m[:, 0].astype(np.int64)
            for path, col in (("metrics/nonzeros", m[:, 1]), ("metrics/groups", m[:, 2]),
                              ("metrics/error_db", to_db(np.sqrt(m[:, 3]))), ("metrics/controller_us", m[:, 4]),
                              ("metrics/actuation_delay_s", m[:, 5])):
                have = ~np.isnan(col)
                if have.any():
                    self.sink.scalars(path, ks[have], col[have])
            self._metrics = []
        for path, rows in self._buf.items():
            if rows:
                self.sink.scalars(path, np.array([r[0] for r in rows], dtype=np.int64),
                                  np.array([r[1] for r in rows], dtype=np.float64))
        self._buf = {}
        self._buffered_periods = 0

    def flush(self, blocking: bool = False) -> None:
        """Send buffered periods towards the file."""
        self._send_buffer()
        self.sink.flush(blocking)

    # -- one period
    def period(self, k: int, result: Any, channel: Any = None) -> None:
        """Log period k of ``result`` (the loop's ``on_period(k, result)`` hook)."""
        if self._closed:
            raise RuntimeError(f"Recorder for {self.path} is closed; period({k}) not logged")
        t0 = time.perf_counter()
        if channel is not None:
            self.channel = channel
        theta, theta_hat, trace = result.vectors(k)
        delay = result.timing[k].actuation_delay_s if k < len(result.timing) else None
        i = self._row(k, len(theta))
        rows = self._rows
        rows["y"][i] = trace.y[self._pick]
        u = rows["u"][i]
        u[:] = trace.u[self._pick]
        self._bar_row(theta, rows["theta"][i])
        self._bar_row(theta_hat, rows["theta_hat"][i])
        u_left = np.asarray(trace.u if trace.u_left is None else trace.u_left, dtype=float)
        jumps = self.signal_idx[u_left[self._pick] != u]
        if delay is not None and delay > 0:          # the switch knot, sampled or not
            jumps = np.union1d(jumps, [min(int(round(delay / (self.T / self.L))), self.L)])
        if len(jumps):
            self._left.append((k * self.T + jumps * (self.T / self.L), u_left[jumps]))
        while len(self._y0) <= k:
            self._y0.append(0.0)
        self._y0[k] = float(trace.y[0])
        us = result.controller_us[k] if k < len(result.controller_us) else math.nan
        self._metrics.append((k, result.nonzeros[k], result.groups[k], result.error_sq[k], us,
                              math.nan if delay is None else delay))
        if delay is not None and delay > 0:
            self._switch(k, delay, trace)
        if k < len(result.plan_source):          # a plan's entry that played (−1: the dropout rule)
            src = result.plan_source[k]
            self._push("metrics/plan_entry", k, -1 if src is None else src[1])
        self._last_k = k
        self._link(result, upto=k + 1)
        self._buffered_periods += 1
        if self._buffered_periods >= self.flush_every:
            self._send_buffer()
        self.overhead_s += time.perf_counter() - t0

    def _row(self, k: int, n_coeffs: int) -> int:
        """The row of the batch's buffers that period k fills: y and u at the logged points, θ and θ̂ as
        bars (they start at ``flush_every`` rows, at most 64, and double when full)."""
        i, rows = len(self._rows_k), self._rows
        if not rows or i == len(rows["y"]):
            n = min(self.flush_every, 64) if not rows else 2 * i
            width = {"y": len(self.signal_idx), "u": len(self.signal_idx), "theta": n_coeffs, "theta_hat": n_coeffs}
            grown = {name: np.empty((n, w)) for name, w in width.items()}
            for name, old in rows.items():
                grown[name][:i] = old
            self._rows = grown
        self._rows_k.append(k)
        return i

    def _bar_row(self, theta: np.ndarray, row: np.ndarray) -> None:
        """θ as its bar chart into ``row``: |θ_m| on the complex basis (or for complex values), else the real
        coefficients."""
        theta = np.asarray(theta)
        if np.iscomplexobj(theta) or self.kind == "complex":
            np.abs(theta, out=row)
        else:
            row[:] = theta

    # -- link accounting and events
    def _link(self, result: Any, upto: int, final: bool = False) -> None:
        ch = self.channel
        periods = getattr(ch, "periods", None)
        if periods is None:
            return
        upto = min(upto, len(periods), result.periods)
        for p in periods[self._link_seen:upto]:
            self._push("link/frame_bytes", p.k, p.frame_bytes)
            self._push("link/wire_bits", p.k, p.wire_bits)
            self._push("link/payload_bits", p.k, p.payload_bits)
            if p.dropout or p.status != "applied":
                why = f": {p.error}" if p.error else ""
                self._event(result, p.k, f"period k={p.k}: θ[{p.k}] not applied ({p.status}{why}); "
                                         f"dropout policy '{getattr(ch, 'dropout', '?')}' played instead", "WARN")
            self._watch.extend(p.frames)
        self._link_seen = max(self._link_seen, upto)
        still = []
        for fr in self._watch:
            fate, reason = fr.fate, fr.reason
            if fate == "pending":
                if not final:
                    still.append(fr)
                    continue
                fate, reason = "lost", "in_flight (still in the link at the end of the run)"
            if fate in BAD_FATES:
                when = "" if fr.t_arrival is None else f", arrived t = {fr.t_arrival:.6g} s"
                self._event(result, fr.k, f"period k={fr.k}: frame {fr.id} (fragment {fr.frag_index}, "
                                          f"{fr.n_bytes} B) {fate}" + (f": {reason}" if reason else "") + when,
                            "ERROR" if fate == "rejected" else "WARN")
        self._watch = still

    def _switch(self, k: int, delay: float, trace: Any) -> None:
        """A marker on u(t) where θ̂[k] took over, and a line in the link events."""
        j = int(round(delay / (self.T / self.L)))
        self.sink.text("link/events", k, f"period k={k}: θ̂[{k}] took over at kT + {delay:.6g} s (knot {j} of "
                                         f"{self.L}); the previous command played before", "DEBUG")
        self.sink.point("signals/switch", k, float(trace.u[min(j, self.L)]), t_s=k * self.T + delay)

    def _event(self, result: Any, k: int, text: str, level: str) -> None:
        self.sink.text("link/events", k, text, level)
        self.sink.point("signals/events", k, self._y0[k] if k < len(self._y0) else 0.0)
        self.n_events += 1

    def _link_from_columns(self, result: Any) -> None:
        """No channel object seen: link metrics and dropout events from ``result.extra``."""
        cols = result.extra.get("period_columns")
        if not cols:
            return
        for key in ("frame_bytes", "wire_bits", "payload_bits"):
            for k, v in enumerate(cols.get(key, [])):
                if v is not None:                     # a period with no controller record has no bits to show
                    self._push(f"link/{key}", k, v)
        for k, (st, drop) in enumerate(zip(cols.get("status", []), cols.get("dropout", []))):
            if drop or st != "applied":
                self._event(result, k, f"period k={k}: θ[{k}] not applied ({st}); dropout policy played", "WARN")

    # -- the end
    def finish(self, result: Any, channel: Any = None, wait: bool = True) -> None:
        """Summary, verdict and the remaining link events; flushes and closes the file.  ``wait=False``
        hands all of it over and ends a writer process's pipe without waiting for the file to be closed:
        the caller writes its own files meanwhile, then calls :meth:`close`, which waits (and raises
        ``RecordingError`` if the writer failed)."""
        if self._finished:
            return
        t0 = time.perf_counter()
        if channel is not None:
            self.channel = channel
        try:
            if getattr(self.channel, "periods", None) is not None:
                self._link(result, upto=result.periods, final=True)
            else:
                self._link_from_columns(result)
            self._send_buffer()
            level = {"ok": "INFO", "poor": "WARN", "unstable": "WARN"}.get(result.verdict, "ERROR")
            self.sink.text("run/log", max(result.periods, 0),
                           f"verdict {result.verdict}: {result.periods}/{self.cfg['sim.periods']} periods"
                           + (f" — {result.message}" if result.message else ""), level)
            self.sink.document("run/summary", self._summary_markdown(result))
            self._finished = True
        finally:
            self.overhead_s += time.perf_counter() - t0
            if wait:
                self.close()
            elif hasattr(self.sink, "end"):
                self.sink.end()

    def _summary_markdown(self, result: Any) -> str:
        s = {k: v for k, v in result.summary().items() if k not in ("config", "period_columns", "report_lines")}
        s["recorder_overhead_s"] = self.overhead_s
        s["link_events_logged"] = self.n_events
        db = result.error_db if result.periods else np.empty(0)
        lines = [f"# verdict: **{result.verdict}**", ""]
        if result.message:
            lines += [result.message, ""]
        lines += [f"- periods completed: {result.periods} / {self.cfg['sim.periods']}",
                  f"- RMS error: {result.rms:.6g}" if result.periods else "- RMS error: n/a",
                  f"- average ‖θ‖₀: {result.average_sparsity:.3f}" if result.periods else "- average ‖θ‖₀: n/a",
                  f"- final ‖e_k‖: {db[-1]:.2f} dB" if db.size else "- final ‖e_k‖: n/a",
                  f"- wall time: {result.wall_s:.3f} s (recorder {self.overhead_s:.3f} s)",
                  f"- link events: {self.n_events}"]
        lines += [f"- {line}" for line in result.extra.get("report_lines", [])]
        lines += ["", "```json", json.dumps(jsonable(s), indent=2, ensure_ascii=False), "```"]
        return "\n".join(lines)

    def close(self) -> None:
        """Send what is buffered and close the file (writes the footer). Safe to call twice.  Raises
        ``cosim.record.writer.RecordingError`` if the writer process could not write the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send_buffer()
        finally:
            self.sink.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and not self._closed:
            try:
                self.sink.text("run/log", max(self._last_k + 1, 0), f"run aborted: {exc_type.__name__}: {exc}",
                               "ERROR")
            except Exception:
                pass
        self.close()


