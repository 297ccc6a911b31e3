"""The layout a recording opens on (stored in the ``.rrd`` by ``Recorder``): signals on the left;
coefficients, per-period metrics and texts on the right; the time panel on ``sim_time``.  A fleet's file
(``cosim.record.fleet``) opens on ``fleet_blueprint``: the medium's lanes above every loop's y and r."""
from __future__ import annotations

import math

import rerun.blueprint as rrb

COLORS = {"y": [31, 119, 180], "r": [255, 127, 14], "u": [44, 160, 44], "e": [214, 39, 40],
           "events": [228, 26, 28], "switch": [152, 78, 163], "theta": [31, 119, 180], "theta_hat": [148, 103, 189]}


def blueprint(period: float = 2 * math.pi, window_periods: float = 3.0) -> rrb.Blueprint:
    """Default layout: signals left; coefficients, metrics and texts right; time panel on sim_time.

    The signal plots show ``window_periods`` periods before the time cursor (and one after); the
    per-period metrics show the whole run.  The time panel follows the newest data, so a finished run
    opens on its last period.
    """
    rng = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_periods * period),
                        end=rrb.TimeRangeBoundary.cursor_relative(seconds=period))
    window = rrb.TimeAxis(view_range=rng)
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))

    def ts(name: str, contents: list[str], axis=whole) -> rrb.TimeSeriesView:
        origin = "/" + contents[0].strip("/").split("/")[0]
        return rrb.TimeSeriesView(name=name, origin=origin, contents=contents, axis_x=axis)

    signals = rrb.Vertical(
        ts("y and r (× link events)", ["/signals/y", "/signals/r", "/signals/events"], window),
        ts("u (DAC output; ◆ θ̂[k] takes over)", ["/signals/u", "/signals/u_left", "/signals/switch"], window),
        ts("e = y − r", ["/signals/e"], window),
        row_shares=[2, 1, 1],
    )
    coefficients = rrb.Horizontal(
        rrb.BarChartView(name="θ[k] (controller)", origin="/coefficients/theta"),
        rrb.BarChartView(name="θ̂[k] (applied by the DAC)", origin="/coefficients/theta_hat"),
    )
    metrics = rrb.Tabs(
        ts("‖θ[k]‖₀", ["/metrics/nonzeros", "/metrics/groups"]),
        ts("‖e_k‖ dB", ["/metrics/error_db"]),
        ts("frame bytes", ["/link/frame_bytes"]),
        ts("wire bits", ["/link/wire_bits", "/link/payload_bits"]),
        ts("controller µs", ["/metrics/controller_us"]),
        ts("actuation delay s", ["/metrics/actuation_delay_s"]),
        ts("plan entry", ["/metrics/plan_entry"]),
    )
    texts = rrb.Tabs(
        rrb.TextLogView(name="link events", origin="/", contents=["/link/events", "/run/log"]),
        rrb.TextDocumentView(name="summary", origin="/run/summary"),
        rrb.TextDocumentView(name="config", origin="/run/config"),
        rrb.TextDocumentView(name="metadata", origin="/run/metadata"),
    )
    right = rrb.Vertical(coefficients, metrics, texts, row_shares=[2, 2, 2])
    return rrb.Blueprint(
        rrb.Horizontal(signals, right, column_shares=[3, 2]),
        time_panel(),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def fleet_blueprint(head: dict, window_periods: float = 3.0) -> rrb.Blueprint:
    """A fleet's layout: left, the medium's lanes (who transmits when, × collisions) above a y/r view per loop
    (a grid up to nine loops, tabs beyond); right, the frames' delays, the medium's and the loops' event logs,
    the fleet summary and spec."""
    period = float(head["T"])
    rng = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_periods * period),
                        end=rrb.TimeRangeBoundary.cursor_relative(seconds=period))
    window = rrb.TimeAxis(view_range=rng)
    loops = head["loops"]
    views = [rrb.TimeSeriesView(name=f"{lp['label']}: y, r (× link events)", origin=f"/{lp['scope']}/signals",
                                contents=[f"/{lp['scope']}/signals/{s}" for s in ("y", "r", "events")], axis_x=window)
             for lp in loops]
    per_loop = rrb.Grid(*views) if len(views) <= 9 else rrb.Tabs(*views)
    lanes = rrb.TimeSeriesView(name="medium: a lane per loop, high while its frame is on the wire (× collision)",
                               origin="/medium", contents=["/medium/lanes/**", "/medium/collisions",
                                                           "/medium/discarded"], axis_x=window)
    right = rrb.Vertical(
        rrb.TimeSeriesView(name="frame delay: arrival − sent [s]", origin="/medium/delay",
                           contents=["/medium/delay/**"]),
        rrb.Tabs(rrb.TextLogView(name="medium frames", origin="/medium/frames"),
                 rrb.TextLogView(name="loops' link events", origin="/",
                                 contents=[f"/{lp['scope']}/link/events" for lp in loops]
                                 + [f"/{lp['scope']}/run/log" for lp in loops] + ["/fleet/log"])),
        rrb.Tabs(rrb.TextDocumentView(name="fleet summary", origin="/fleet/summary"),
                 rrb.TextDocumentView(name="spec", origin="/fleet/spec")),
        row_shares=[2, 2, 2])
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(lanes, per_loop, row_shares=[1, 2]), right, column_shares=[3, 2]),
        time_panel(),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def time_panel() -> rrb.TimePanel:
    """The time panel on ``sim_time``, following the newest data where the SDK lets a blueprint say so
    (``TimePanel(play_state=...)`` in rerun-sdk 0.41; 0.46 has no such argument, and the viewer's own
    default play state applies)."""
    import inspect
    kw = {"timeline": "sim_time", "state": "collapsed"}
    if "play_state" in inspect.signature(rrb.TimePanel.__init__).parameters:
        kw["play_state"] = "following"
    return rrb.TimePanel(**kw)
