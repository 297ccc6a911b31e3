"""Stream a run into a rerun recording (``run.rrd``) that explains itself.

Usage (the loop's ``on_period`` hook)::

    channel = cosim.assemble.make_channel(cfg)        # optional: lets the recorder see link events live
    rec = Recorder(out / "run.rrd", cfg, channel=channel)
    result = cosim.loop.run(cfg, channel=channel, on_period=rec.period)
    rec.finish(result, channel)

The file is opened with ``RecordingStream.save(path, default_blueprint=...)`` at construction, so the
layout of ``cosim.record.blueprint.blueprint`` is stored in the file and ``rerun run.rrd`` opens on it.  Periods are
buffered and handed to the SDK (which streams them into the file) every ``flush_every`` periods and
on finish/close, so a run that stops half-way — verdict ``unstable``/``failed``, or an exception (use
the recorder as a context manager) — leaves a readable file with every completed period; a process
killed outright loses at most the last ``flush_every`` periods (the file then has no footer, which
``cosim.record.readback.read_back`` reports).

Content (entity paths; timelines ``sim_time`` = simulated seconds, ``period`` = k):

=============================  =====================  ===============================================
``signals/y``, ``/r``,         sim_time               y, r, u, e = y − r on the L+1 communication points
``/u``, ``/e``                                        t = (kL + i)·T/L, i = 0..L of every period (one
                                                      ``send_columns`` per entity per batch of periods;
                                                      i = L of period k and i = 0 of k+1 share a time)
``signals/events``             sim_time               marker at (kT, y(kT)) for every link event
``signals/switch``             sim_time               marker at (kT + d_k, u) where a delayed θ̂[k] took over
``coefficients/theta``,        period + sim_time=kT   bar charts: |θ_m| over m = −M..M (complex basis)
``coefficients/theta_hat``                            or the real coefficients over positions 0..N−1
``metrics/nonzeros``,          period + sim_time=kT   ‖θ[k]‖₀ (``metrics.nonzero_count``), nonzero
``/groups``, ``/error_db``,                           groups, ‖e_k‖₂ in dB, controller time per period
``/controller_us``, ``/actuation_delay_s``          ... and the actuation delay d_k (θ̂[k] arrived periods)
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
per-period ``rr.log`` is the fallback).  Only link events and the run log use ``rr.log``.
``flush_every=1`` gives one call per entity per period, at several times the cost.
"""
from __future__ import annotations

import json
import math
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from ..config import Config
from .blueprint import COLORS, blueprint
from .columns import tensor_column
from .metadata import config_toml, jsonable, versions
from ..model.metrics import to_db

SIGNALS = ("y", "r", "u", "e")
PERIOD_SCALARS = ("metrics/nonzeros", "metrics/groups", "metrics/error_db", "metrics/controller_us")
LINK_SCALARS = ("link/frame_bytes", "link/wire_bits", "link/payload_bits")
BAD_FATES = ("late", "lost", "rejected")

# ------------------------------------------------------------------------------------------- recorder
class Recorder:
    """Streams one run into ``path`` (see the module docstring for the content).

    ``strict=True`` turns rerun's strict mode on for the recorder's lifetime (bad calls raise instead
    of warning and dropping data; restored on close).  ``channel`` (or the ``channel`` argument of
    :meth:`period`) is the run's channel; with a ``NetworkChannel`` the link metrics and events are
    logged as the periods complete, otherwise :meth:`finish` logs them from the result.
    ``overhead_s`` accumulates the wall time spent in the recorder.
    """

    def __init__(self, path: str | Path, cfg: Config, application_id: str = "cosim-ncs", strict: bool = False,
                 channel: Any = None, flush_every: int = 10, recording_id: str | None = None) -> None:
        t0 = time.perf_counter()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.channel = channel
        self.strict = bool(strict)
        self.flush_every = max(1, int(flush_every))
        self._strict_before: bool | None = None
        if self.strict:
            self._strict_before = rr.strict_mode()
            rr.set_strict_mode(True)
        from ..assemble import reference_function
        self.reference = reference_function(cfg)
        self.T = float(cfg["sim.period"])
        self.L = int(cfg["sim.steps_per_period"])
        self.M = int(cfg["basis.harmonics"])
        self.kind = cfg["basis.kind"]
        # bar chart x axis: m = −M..M (complex) or the real-basis position 0..N−1
        self._abscissa = (np.arange(-self.M, self.M + 1) if self.kind == "complex"
                          else np.arange(cfg.n_coeffs)).astype(np.float64)
        self.recording_id = recording_id or uuid.uuid4().hex
        self.rec = rr.RecordingStream(application_id, recording_id=self.recording_id)
        self.rec.save(self.path, default_blueprint=blueprint(self.T))
        self._closed = False
        self._finished = False
        self._buf: dict[str, list[tuple[int, float]]] = {}
        self._sig: list[tuple[np.ndarray, ...]] = []          # (t, y, r, u) per buffered period
        self._bars_k: list[int] = []
        self._bars_rows: dict[str, list[np.ndarray]] = {"theta": [], "theta_hat": []}
        self.bulk_bars = True
        self._buffered_periods = 0
        self._last_k = -1
        self._link_seen = 0               # channel.periods already logged
        self._watch: list[Any] = []       # FrameRecords whose fate is still pending
        self.n_events = 0
        self._log_static()
        self.overhead_s = time.perf_counter() - t0

    # -- static content
    def _log_static(self) -> None:
        log = self._log
        for s in SIGNALS:
            log(f"signals/{s}", rr.SeriesLines(colors=COLORS[s], names=s), static=True)
        # bar chart x axis (m = −M..M, or real-basis positions) and colour, static; values per period
        for name in ("theta", "theta_hat"):
            proto = rr.BarChart(np.zeros(self._abscissa.size), abscissa=self._abscissa, color=COLORS[name])
            log(f"coefficients/{name}", [b for b in proto.as_component_batches()
                                         if not str(b.component_descriptor()).endswith(":values")], static=True)
        log("signals/switch", rr.SeriesPoints(colors=COLORS["switch"], names="θ̂[k] takes over",
                                              markers="diamond", marker_sizes=8.0), static=True)
        log("signals/events", rr.SeriesPoints(colors=COLORS["events"], names="link event",
                                              markers="cross", marker_sizes=12.0), static=True)
        for path, name in (("metrics/nonzeros", f"‖θ‖₀ ({self.cfg['metrics.nonzero_count']})"),
                           ("metrics/groups", "nonzero groups"), ("metrics/error_db", "‖e_k‖₂ [dB]"),
                           ("metrics/controller_us", "controller [µs]"),
                           ("metrics/actuation_delay_s", "actuation delay d_k [s]"), ("link/frame_bytes", "MAVLink bytes"),
                           ("link/wire_bits", "wire bits (with IP/UDP)"), ("link/payload_bits", "θ payload bits")):
            log(path, rr.SeriesLines(names=name), static=True)
        log("run/config", rr.TextDocument(config_toml(self.cfg), media_type="text/plain"), static=True)
        meta = {"recording_id": self.recording_id, "config_source": self.cfg.source, "seed": self.cfg["sim.seed"],
                "plant_model": self.cfg["plant.model"], "control_method": self.cfg["control.method"],
                "periods_requested": self.cfg["sim.periods"], "period_s": self.T, "steps_per_period": self.L,
                "basis": f"{self.kind}, M = {self.M}, N = {self.cfg.n_coeffs}",
                "channel_enabled": self.cfg["channel.enabled"], "versions": versions()}
        md = ["# cosim-ncs run", "", "| key | value |", "| --- | --- |"]
        md += [f"| {k} | {v} |" for k, v in meta.items() if k != "versions"]
        md += ["", "## versions", "", "| package | version |", "| --- | --- |"]
        md += [f"| {k} | {v} |" for k, v in meta["versions"].items()]
        md += ["", "```json", json.dumps(jsonable(meta), indent=2), "```"]
        log("run/metadata", rr.TextDocument("\n".join(md), media_type=rr.MediaType.MARKDOWN), static=True)
        rr.send_recording_name(f"{self.cfg.source or 'run'} · {self.cfg['plant.model']} · "
                               f"{self.cfg['control.method']} · seed {self.cfg['sim.seed']}", recording=self.rec)
        self._at(0)
        ch = self.cfg.section("channel")
        link = ("ideal channel (θ̂ = θ, no frames)" if not ch.get("enabled") else
                "network channel: " + ", ".join(f"{k}={ch[k]}" for k in ("rate_bps", "delay_s", "loss", "deadline_s",
                                                                        "dropout", "index_coding", "value_coding")
                                                if k in ch))
        log("link/events", rr.TextLog(f"link: {link}", level="INFO"))
        log("run/log", rr.TextLog(f"run started: {self.cfg['sim.periods']} periods of T = {self.T:g} s, "
                                  f"plant {self.cfg['plant.model']}, method {self.cfg['control.method']}",
                                  level="INFO"))

    # -- helpers
    def _log(self, path: str, *args: Any, static: bool = False) -> None:
        self.rec.log(path, *args, static=static, strict=self.strict or None)

    def _at(self, k: int) -> None:
        self.rec.set_time("period", sequence=int(k))
        self.rec.set_time("sim_time", duration=k * self.T)

    def _push(self, path: str, k: int, value: float) -> None:
        self._buf.setdefault(path, []).append((int(k), float(value)))

    def _send_buffer(self) -> None:
        strict = self.strict or None
        if self._sig:
            t = np.concatenate([p[0] for p in self._sig])
            y, r, u = (np.concatenate([p[j] for p in self._sig]) for j in (1, 2, 3))
            idx = [rr.TimeColumn("sim_time", duration=t)]
            for name, v in (("y", y), ("r", r), ("u", u), ("e", y - r)):
                self.rec.send_columns(f"signals/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=v),
                                      strict=strict)
            self._sig = []
        if self._bars_k:
            ks = np.array(self._bars_k, dtype=np.int64)
            for name, rows in self._bars_rows.items():
                self._send_bars(f"coefficients/{name}", ks, np.vstack(rows))
            self._bars_k = []
            self._bars_rows = {"theta": [], "theta_hat": []}
        for path, rows in self._buf.items():
            if not rows:
                continue
            ks = np.array([r[0] for r in rows], dtype=np.int64)
            self.rec.send_columns(path, indexes=[rr.TimeColumn("period", sequence=ks),
                                                 rr.TimeColumn("sim_time", duration=ks * self.T)],
                                  columns=rr.Scalars.columns(scalars=np.array([r[1] for r in rows])),
                                  strict=strict)
        self._buf = {}
        self._buffered_periods = 0

    def flush(self, blocking: bool = False) -> None:
        """Send buffered per-period scalars and push the SDK's batches towards the file."""
        self._send_buffer()
        self.rec.flush(timeout_sec=1e38 if blocking else 0.0)

    # -- one period
    def period(self, k: int, result: Any, channel: Any = None) -> None:
        """Log period k of ``result`` (the loop's ``on_period(k, result)`` hook)."""
        if self._closed:
            raise RuntimeError(f"Recorder for {self.path} is closed; period({k}) not logged")
        t0 = time.perf_counter()
        if channel is not None:
            self.channel = channel
        trace = result.traces[k]
        i = np.arange(self.L + 1)
        t = (k * self.L + i) * (self.T / self.L)
        y = np.asarray(trace.y, dtype=float)
        r = self.reference(t)
        self._sig.append((t, y, r, np.asarray(trace.u, dtype=float)))
        self._bars_k.append(k)
        self._bars_rows["theta"].append(self._bars(result.theta[k]))
        self._bars_rows["theta_hat"].append(self._bars(result.theta_hat[k]))
        self._push("metrics/nonzeros", k, result.nonzeros[k])
        self._push("metrics/groups", k, result.groups[k])
        self._push("metrics/error_db", k, float(to_db(math.sqrt(result.error_sq[k]))))
        if k < len(result.controller_us):
            self._push("metrics/controller_us", k, result.controller_us[k])
        delay = result.timing[k].actuation_delay_s if k < len(result.timing) else None
        if delay is not None:
            self._push("metrics/actuation_delay_s", k, delay)
            if delay > 0:
                self._switch(k, delay, trace)
        self._last_k = k
        self._link(result, upto=k + 1)
        self._buffered_periods += 1
        if self._buffered_periods >= self.flush_every:
            self._send_buffer()
        self.overhead_s += time.perf_counter() - t0

    def _send_bars(self, path: str, ks: np.ndarray, rows: np.ndarray) -> None:
        """Bar charts of several periods: one ``send_columns`` with a hand-built TensorData column
        (the SDK's ``BarChart`` converter refuses batches); per-period ``log`` if that is refused."""
        if self.bulk_bars:
            try:
                col = tensor_column(rows)
                self.rec.send_columns(path, indexes=[rr.TimeColumn("period", sequence=ks),
                                                     rr.TimeColumn("sim_time", duration=ks * self.T)],
                                      columns=[col], strict=True)
                return
            except Exception:            # SDK internals changed: fall back to the documented path
                if self.strict:
                    raise
                self.bulk_bars = False
        for k, row in zip(ks, rows):
            self._at(int(k))
            self._log(path, rr.BarChart(row))

    def _bars(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta)
        return np.abs(theta).astype(np.float64) if np.iscomplexobj(theta) or self.kind == "complex" \
            else theta.astype(np.float64)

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
        self._at(k)
        self._log("link/events", rr.TextLog(f"period k={k}: θ̂[{k}] took over at kT + {delay:.6g} s (knot {j} of "
                                            f"{self.L}); the previous command played before", level="DEBUG"))
        self.rec.set_time("sim_time", duration=k * self.T + delay)
        self._log("signals/switch", rr.Scalars(float(trace.u[min(j + 1, self.L)])))

    def _event(self, result: Any, k: int, text: str, level: str) -> None:
        self._at(k)
        self._log("link/events", rr.TextLog(text, level=level))
        y0 = float(result.traces[k].y[0]) if k < len(result.traces) else 0.0
        self._log("signals/events", rr.Scalars(y0))
        self.n_events += 1

    def _link_from_columns(self, result: Any) -> None:
        """No channel object seen: link metrics and dropout events from ``result.extra``."""
        cols = result.extra.get("period_columns")
        if not cols:
            return
        for key in ("frame_bytes", "wire_bits", "payload_bits"):
            for k, v in enumerate(cols.get(key, [])):
                self._push(f"link/{key}", k, v)
        for k, (st, drop) in enumerate(zip(cols.get("status", []), cols.get("dropout", []))):
            if drop or st != "applied":
                self._event(result, k, f"period k={k}: θ[{k}] not applied ({st}); dropout policy played", "WARN")

    # -- the end
    def finish(self, result: Any, channel: Any = None) -> None:
        """Summary, verdict and the remaining link events; flushes and closes the file."""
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
            k_end = max(result.periods, 0)
            self._at(k_end)
            level = "INFO" if result.verdict == "ok" else ("WARN" if result.verdict == "unstable" else "ERROR")
            self._log("run/log", rr.TextLog(f"verdict {result.verdict}: {result.periods}/{self.cfg['sim.periods']} "
                                            f"periods" + (f" — {result.message}" if result.message else ""),
                                            level=level))
            self._log("run/summary", rr.TextDocument(self._summary_markdown(result),
                                                     media_type=rr.MediaType.MARKDOWN), static=True)
            self._finished = True
        finally:
            self.overhead_s += time.perf_counter() - t0
            self.close()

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
        """Flush and close the file (writes the footer). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send_buffer()
            self.rec.flush()
            self.rec.disconnect()
        finally:
            if self._strict_before is not None:
                rr.set_strict_mode(self._strict_before)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and not self._closed:
            try:
                self._at(max(self._last_k + 1, 0))
                self._log("run/log", rr.TextLog(f"run aborted: {exc_type.__name__}: {exc}", level="ERROR"))
            except Exception:
                pass
        self.close()


