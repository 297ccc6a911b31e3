"""``cosim fleet``: many loops sharing one medium (``cosim.fleet``), a row per loop and the medium's timeline.

    cosim fleet SPEC.toml --out DIR [--no-alone] [--no-rerun] [--quiet]

Writes DIR/summary.json (the fleet: medium, utilisation, worst and mean RMS relative to each loop alone on
an ideal link, Jain's fairness; a row per loop), DIR/loops.csv (those rows) and DIR/medium.csv (one row per
frame on a shared medium: loop, direction, sent, start, end, arrival, queueing, transmission, fate, cause,
collisions), DIR/medium.png (the medium's schedule over the first periods) and DIR/fleet.rrd (a rerun
recording: an entity tree per loop and the medium's timeline, ``cosim.record.fleet``).  Exit 0 when every
loop ends ok, 1 otherwise, 2 for a spec that cannot run.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from .args import work_progress

EPILOG = """\
spec (TOML):
  name = "three paper loops"
  [medium]
  kind = "shared_fifo"     # shared_fifo | priority | tdma | round_robin | csma | try_once_discard | private
  rate_bps = 6000          # the medium's line; delay_s, jitter_s, loss, seed as on a link
  # priority: policy = "static" (a [[loop]]'s priority, lower first) | "edf"; tdma: slot_s, cycle = [0, 1, ...];
  # round_robin: token_s; csma: slot_s, max_attempts; try_once_discard: slot_s

  [[loop]]
  config = "paper"         # a preset, or a config file (relative to the spec)
  set = {"plant.model" = "exact", "sim.seed" = 1}
  phase_s = 0.0            # period k of this loop starts at phase_s + kT
  priority = 0

  [[loop]]
  set = {"plant.model" = "exact", "control.method" = "l2", "sim.seed" = 2}

Every loop sends real frames; on a shared medium its links are the medium's (a loop's channel.rate_bps,
channel.loss, ... are refused). medium.kind = "private": each loop on its own links, as `cosim run`.
"""


def _exit_help() -> str:
    from ..exits import EXIT_HELP
    return EXIT_HELP


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("fleet", help="many loops sharing one medium: a row per loop, the medium's timeline",
                              description="Run every loop of a fleet spec on one medium, as a discrete-event "
                                          "simulation in simulated time, and write DIR/summary.json, "
                                          "DIR/loops.csv, DIR/medium.csv, DIR/medium.png and the rerun "
                                          "recording DIR/fleet.rrd.",
                              epilog=EPILOG + "\n\n" + _exit_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.toml", help="the fleet spec")
    p.add_argument("--out", metavar="DIR", required=True, help="where the files go")
    p.add_argument("--no-alone", action="store_true", help="skip each loop's run alone on an ideal link (the "
                   "reference of the relative RMS and the fairness index)")
    p.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording fleet.rrd")
    p.add_argument("--view", action="store_true", help="open the rerun viewer on the recording afterwards")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_fleet)
    return p


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def medium_rows(fr) -> list[dict]:
    if fr.medium is None:
        return []
    return [{"frame": f.id, "loop": f.station, "direction": f.port, "wire_bytes": f.wire_bytes,
             "sent_s": f.t_sent, "start_s": f.t_start, "end_s": f.t_end, "arrival_s": f.t_arrival,
             "queueing_s": f.queueing_s, "transmission_s": f.transmission_s, "fate": f.fate, "cause": f.cause,
             "collisions": len(f.collisions)} for f in fr.medium.timeline()]


def schedule_png(fr, path: Path, periods: int = 3) -> None:
    """The medium's schedule over the first ``periods`` periods of the longest loop: a row per loop, a bar per
    transmission (state frames light, control frames dark), a cross per collision, a dot per discarded frame."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    loops = fr.spec.loops
    t_end = periods * max(lp.config["sim.period"] for lp in loops)
    fig, ax = plt.subplots(figsize=(11, 0.5 + 0.45 * len(loops)))
    colours = {"state": "#9ecae1", "control": "#08519c"}
    for f in fr.medium.timeline():
        if f.t_sent > t_end:
            break
        y = f.station
        if f.t_start is not None:
            ax.broken_barh([(f.t_start, max(f.t_end - f.t_start, t_end * 2e-4))], (y - 0.35, 0.7),
                           facecolors=colours.get(f.port, "grey"))
        for c in f.collisions:
            ax.plot(c, y, "x", color="#cb181d", ms=6)
        if f.cause == "discarded":
            ax.plot(f.t_sent, y, ".", color="grey", ms=5)
    for lp in loops:
        T = lp.config["sim.period"]
        for k in range(int((t_end - lp.phase_s) // T) + 1):
            ax.plot([lp.phase_s + k * T] * 2, [lp.index - 0.45, lp.index + 0.45], color="black", lw=0.8)
    ax.set_yticks([lp.index for lp in loops], [lp.name for lp in loops])
    ax.set_xlim(0, t_end)
    ax.set_ylim(-0.6, len(loops) - 0.4)
    ax.invert_yaxis()
    ax.set_xlabel("time on the medium (s); ticks: each loop's period starts")
    kind = fr.spec.medium.get("kind", "shared_fifo")
    ax.set_title(f"{fr.spec.name}: {kind} schedule, state frames light, θ frames dark, collisions ×", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_fleet(fr, out: Path, extra: dict | None = None) -> tuple[dict, list[Path]]:
    """DIR/summary.json (``cosim.fleet.summary``, with ``extra`` merged in), loops.csv, medium.csv and, on a
    shared medium, medium.png; returns the summary and the paths written."""
    from .. import fleet
    from ..atomic import write_text
    s = {**fleet.summary(fr), **(extra or {})}
    write_text(out / "summary.json", json.dumps(s, indent=1, default=lambda v: None) + "\n")
    write_text(out / "loops.csv", _csv(s["loops"]))
    write_text(out / "medium.csv", _csv(medium_rows(fr)))
    wrote = [out / "summary.json", out / "loops.csv", out / "medium.csv"]
    if fr.medium is not None:
        schedule_png(fr, out / "medium.png")
        wrote.append(out / "medium.png")
    return s, wrote


def cmd_fleet(args) -> int:
    from .. import fleet
    from ..record.writer import RecordingError
    spec = fleet.read_spec(args.spec)           # every check before anything runs (FleetSpecError: exit 2)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bar = work_progress("fleet", "period", args.quiet)
    recorder, recording_failed = None, None
    if not args.no_rerun:
        from ..record.fleet import FleetRecorder
        recorder = FleetRecorder(out / "fleet.rrd", spec)
    try:
        fr = fleet.run(spec, progress=bar, alone=not args.no_alone, hook=recorder.hook if recorder else None)
        if recorder:
            recorder.finish(fr)
    except RecordingError as err:       # the fleet ran; only its recording could not be written
        recording_failed = err
    except BaseException as err:        # the file keeps every period the loops completed, and why it stopped
        if recorder:
            recorder.stopped(err)
        raise
    finally:
        if recorder:
            try:
                recorder.close()
            except RecordingError as err:
                recording_failed = err
        if bar is not None:
            bar.close()
    s, wrote = write_fleet(fr, out)
    if recorder and not recording_failed:
        wrote.append(out / "fleet.rrd")
    for line in fleet.report_lines(s):
        print(line)
    if recording_failed:
        print(f"  warning: {recording_failed}", file=sys.stderr)
    print(f"  wrote {', '.join(str(p) for p in wrote)}")
    if args.view and recorder and not recording_failed:
        from ..record.viewer import view
        view(out / "fleet.rrd")
    from ..exits import exit_status
    return exit_status([row["verdict"] for row in s["loops"]])
