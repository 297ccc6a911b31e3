"""The rerun side of a recording: ``RerunSink`` turns batches of plain arrays into ``send_columns`` and
``log`` calls on one ``RecordingStream`` saved to a file.  It is the only module that calls the rerun SDK
while a run records, and it runs either in the run's process or in a writer process of its own
(``cosim.record.writer``), so what it takes — the run's ``head`` (``cosim.record.metadata.recording_head``) and the batches —
are plain picklable values, and it imports none of the configuration code (of the model only
``cosim.model.reference``, to compute signals/r from the head's numbers).

A fleet (``cosim.record.fleet``) writes one file with a scope per loop: its ``head`` lists the loops'
heads (``head["loops"]``, each with its ``scope`` — the entity prefix ``loops/<name>`` — and its
``phase_s``), every call takes ``scope=`` and lands under that prefix, and a loop's times are its own
(period k starts at kT) shifted onto the fleet's clock: ``sim_time`` = phase_s + kT.  ``medium`` logs the
shared medium's timeline (``cosim.record.fleet`` lists the entities).

The file is opened with ``RecordingStream.save(path, default_blueprint=...)``, so the layout of
``cosim.record.blueprint.blueprint`` is stored in it and ``rerun run.rrd`` opens on it.  The entities and
timelines are listed in ``cosim.record.recorder``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from .blueprint import COLORS, blueprint
from .columns import bar_chart_style, tensor_column
from .metadata import jsonable, versions
from ..model.reference import reference

SIGNALS = ("y", "r", "u", "e")
LEVELS = ("DEBUG", "INFO", "WARN", "ERROR")


def warm_up() -> None:
    """Build each archetype and column kind once, writing nothing: the SDK loads parts of itself on first
    use (a few tens of ms), which a writer waiting for its run's first message can pay before it comes."""
    rr.SeriesLines(colors=COLORS["y"], names="y")
    rr.SeriesPoints(colors=COLORS["events"], names="e", markers="cross", marker_sizes=1.0)
    bar_chart_style(np.zeros(2), COLORS["theta"])
    rr.TextDocument("", media_type=rr.MediaType.MARKDOWN)
    rr.TextLog("", level="INFO")
    rr.Scalars(0.0)
    rr.Scalars.columns(scalars=np.zeros(2))
    rr.TimeColumn("sim_time", duration=np.zeros(2))
    tensor_column(np.zeros((1, 2)))
    blueprint(1.0)


class RerunSink:
    """One rerun recording file, written from batches (see the module docstring).

    ``strict=True`` turns rerun's strict mode on for the sink's lifetime (bad calls raise instead of
    warning and dropping data; restored on close)."""

    def __init__(self, path: str | Path, head: dict[str, Any], recording_id: str, strict: bool = False,
                 application_id: str = "cosim-ncs") -> None:
        self.path, self.head, self.strict = Path(path), head, bool(strict)
        self._strict_before: bool | None = None
        if self.strict:
            self._strict_before = rr.strict_mode()
            rr.set_strict_mode(True)
        self.T = float(head["T"])
        self.recording_id = recording_id
        self.bulk_bars = True
        self._closed = False
        loops = head.get("loops")
        #: scope → (T, phase_s): the loop's period and where its time 0 sits on the file's sim_time
        self._scopes: dict[str, tuple[float, float]] = {"": (self.T, 0.0)}
        #: scope → the loop's reference r(t) as plain numbers (``recording_head``)
        self._references: dict[str, dict[str, Any]] = {"": head.get("reference")}
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        if loops is None:
            self.rec.save(self.path, default_blueprint=blueprint(self.T))
            self._log_static(head)
        else:
            from .blueprint import fleet_blueprint
            self.rec.save(self.path, default_blueprint=fleet_blueprint(head))
            for loop in loops:
                self._scopes[loop["scope"]] = (float(loop["T"]), float(loop["phase_s"]))
                self._references[loop["scope"]] = loop.get("reference")
                self._log_static(loop, loop["scope"] + "/")
            self._log_medium_static(head)
        rr.send_recording_name(head["name"], recording=self.rec)

    # -- static content
    def _log_static(self, head: dict[str, Any], prefix: str = "") -> None:
        def log(path: str, *args: Any, static: bool = False) -> None:
            self._log(prefix + path, *args, static=static)
        for s in SIGNALS:
            log(f"signals/{s}", rr.SeriesLines(colors=COLORS[s], names=s), static=True)
        # bar chart x axis (m = −M..M, or real-basis positions) and colour, static; values per period
        abscissa = np.asarray(head["abscissa"], dtype=np.float64)
        for name in ("theta", "theta_hat"):
            log(f"coefficients/{name}", bar_chart_style(abscissa, COLORS[name]), static=True)
        log("signals/u_left", rr.SeriesPoints(colors=COLORS["u"], names="u left limit (where the DAC jumps)",
                                              markers="circle", marker_sizes=3.0), static=True)
        log("signals/switch", rr.SeriesPoints(colors=COLORS["switch"], names="θ̂[k] takes over",
                                              markers="diamond", marker_sizes=8.0), static=True)
        log("signals/events", rr.SeriesPoints(colors=COLORS["events"], names="link event",
                                              markers="cross", marker_sizes=12.0), static=True)
        for path, name in (("metrics/nonzeros", head["nonzeros_label"]),
                           ("metrics/groups", "nonzero groups"), ("metrics/error_db", "‖e_k‖₂ [dB]"),
                           ("metrics/controller_us", "controller [µs]"),
                           ("metrics/actuation_delay_s", "actuation delay d_k [s]"),
                           ("metrics/plan_entry", "plan entry played (−1: dropout rule)"),
                           ("link/frame_bytes", "MAVLink bytes"),
                           ("link/wire_bits", "wire bits (with IP/UDP)"), ("link/payload_bits", "θ payload bits")):
            log(path, rr.SeriesLines(names=name), static=True)
        log("run/config", rr.TextDocument(head["config_toml"], media_type="text/plain"), static=True)
        meta = {**head["meta"], "versions": versions()}
        md = ["# cosim-ncs run", "", "| key | value |", "| --- | --- |"]
        md += [f"| {k} | {v} |" for k, v in meta.items() if k != "versions"]
        md += ["", "## versions", "", "| package | version |", "| --- | --- |"]
        md += [f"| {k} | {v} |" for k, v in meta["versions"].items()]
        md += ["", "```json", json.dumps(jsonable(meta), indent=2), "```"]
        log("run/metadata", rr.TextDocument("\n".join(md), media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_medium_static(self, head: dict[str, Any]) -> None:
        """The fleet's spec and the medium's series styles: a lane per loop, collision and discard markers."""
        for loop in head["loops"]:
            self._log(f"medium/lanes/{loop['label']}", rr.SeriesLines(names=loop["label"]), static=True)
            self._log(f"medium/delay/{loop['label']}", rr.SeriesPoints(names=loop["label"], marker_sizes=3.0),
                      static=True)
        self._log("medium/collisions", rr.SeriesPoints(colors=COLORS["events"], names="collision",
                                                       markers="cross", marker_sizes=8.0), static=True)
        self._log("medium/discarded", rr.SeriesPoints(colors=[128, 128, 128], names="discarded",
                                                      markers="circle", marker_sizes=4.0), static=True)
        self._log("fleet/spec", rr.TextDocument(head["spec_text"], media_type="text/plain"), static=True)

    # -- helpers
    def _log(self, path: str, *args: Any, static: bool = False) -> None:
        self.rec.log(path, *args, static=static, strict=self.strict or None)

    @staticmethod
    def _in(scope: str, path: str) -> str:
        return f"{scope}/{path}" if scope else path

    def _at(self, k: int, t_s: float | None = None, scope: str = "") -> None:
        T, phase = self._scopes[scope]
        self.rec.set_time("period", sequence=int(k))
        self.rec.set_time("sim_time", duration=phase + (k * T if t_s is None else t_s))

    def _period_index(self, ks: np.ndarray, scope: str = "") -> list:
        T, phase = self._scopes[scope]
        return [rr.TimeColumn("period", sequence=ks), rr.TimeColumn("sim_time", duration=phase + ks * T)]

    # -- batches (``scope``: a fleet's loop, see the module docstring; times are the loop's own)
    def signals(self, t: np.ndarray, y: np.ndarray, r: np.ndarray | None, u: np.ndarray, scope: str = "",
                left: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """y, r and u (its right limits) at the times t (s), and e = y − r; ``left``: (times, u's left limits)
        where they differ from u (``PeriodTrace``).  ``r=None``: r(t) from the head's ``reference``
        (``cosim.model.reference``), computed here rather than in the run's process."""
        phase = self._scopes[scope][1]
        if r is None:
            ref = self._references[scope]
            r = reference(t, ref["offset"], ref["sin"], ref["cos"])
        idx = [rr.TimeColumn("sim_time", duration=phase + np.asarray(t, dtype=np.float64))]
        series = [("y", idx, y), ("r", idx, r), ("u", idx, u), ("e", idx, y - r)]
        if left is not None and len(left[0]):
            series.append(("u_left", [rr.TimeColumn("sim_time", duration=phase + np.asarray(left[0], np.float64))],
                           left[1]))
        for name, index, v in series:
            self.rec.send_columns(self._in(scope, f"signals/{name}"), indexes=index,
                                  columns=rr.Scalars.columns(scalars=np.asarray(v, dtype=np.float64)),
                                  strict=self.strict or None)

    def scalars(self, path: str, ks: np.ndarray, values: np.ndarray, scope: str = "") -> None:
        """One value per period k on ``path`` (timelines period and sim_time = kT)."""
        self.rec.send_columns(self._in(scope, path),
                              indexes=self._period_index(np.asarray(ks, dtype=np.int64), scope),
                              columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
                              strict=self.strict or None)

    def bars(self, path: str, ks: np.ndarray, rows: np.ndarray, scope: str = "") -> None:
        """Bar charts of several periods: one ``send_columns`` with a hand-built TensorData column
        (the SDK's ``BarChart`` converter refuses batches); per-period ``log`` if that is refused."""
        ks = np.asarray(ks, dtype=np.int64)
        path = self._in(scope, path)
        if self.bulk_bars:
            try:
                self.rec.send_columns(path, indexes=self._period_index(ks, scope), columns=[tensor_column(rows)],
                                      strict=True)
                return
            except Exception:            # SDK internals changed: fall back to the documented path
                if self.strict:
                    raise
                self.bulk_bars = False
        for k, row in zip(ks, rows):
            self._at(int(k), scope=scope)
            self._log(path, rr.BarChart(row))

    def text(self, path: str, k: int, text: str, level: str, t_s: float | None = None, scope: str = "") -> None:
        """A TextLog line at period k (sim_time kT, or ``t_s``)."""
        self._at(k, t_s, scope)
        self._log(self._in(scope, path), rr.TextLog(text, level=level if level in LEVELS else "INFO"))

    def point(self, path: str, k: int, value: float, t_s: float | None = None, scope: str = "") -> None:
        """A series point (link event or switch marker) at period k."""
        self._at(k, t_s, scope)
        self._log(self._in(scope, path), rr.Scalars(float(value)))

    def document(self, path: str, text: str, markdown: bool = True, scope: str = "") -> None:
        self._log(self._in(scope, path),
                  rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN if markdown else "text/plain"), static=True)

    def medium(self, lanes: dict[str, tuple[np.ndarray, np.ndarray]], delays: dict[str, tuple[np.ndarray, np.ndarray]],
               collisions: tuple[np.ndarray, np.ndarray], discarded: tuple[np.ndarray, np.ndarray],
               log: tuple[np.ndarray, list[str], list[str]]) -> None:
        """The medium's timeline on the fleet's sim_time (times in s): per loop label a lane (t, level) and
        the frames' delays (t_sent, arrival − sent); the collision and discard markers (t, lane); a TextLog
        line per frame (t_sent, text, level)."""
        def col(path: str, t: np.ndarray, v: np.ndarray) -> None:
            if len(t):
                self.rec.send_columns(path, indexes=[rr.TimeColumn("sim_time", duration=np.asarray(t, np.float64))],
                                      columns=rr.Scalars.columns(scalars=np.asarray(v, np.float64)),
                                      strict=self.strict or None)
        for label, (t, v) in lanes.items():
            col(f"medium/lanes/{label}", t, v)
        for label, (t, v) in delays.items():
            col(f"medium/delay/{label}", t, v)
        col("medium/collisions", *collisions)
        col("medium/discarded", *discarded)
        t, texts, levels = log
        if len(t):
            self.rec.send_columns("medium/frames", indexes=[rr.TimeColumn("sim_time", duration=np.asarray(t, np.float64))],
                                  columns=rr.TextLog.columns(text=texts, level=levels), strict=self.strict or None)

    def flush(self, blocking: bool = False) -> None:
        self.rec.flush(timeout_sec=1e38 if blocking else 0.0)

    def status(self) -> dict[str, Any]:
        return {"bulk_bars": self.bulk_bars}

    def close(self) -> None:
        """Flush and close the file (writes the footer). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush()
            self.rec.disconnect()
        finally:
            if self._strict_before is not None:
                rr.set_strict_mode(self._strict_before)
