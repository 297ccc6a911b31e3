"""``cosim run``: one closed-loop run; prints the verdict and metrics, writes the run directory.

    cosim run [PRESET | FILE.toml] [--method l1|l2|l2-truncated] [--set key=value ...] [--out DIR] [--view]
"""
from __future__ import annotations

import sys
from pathlib import Path

from .args import LaterProgress, add_config_args, config_from_args, period_progress, work_progress
from .report import metric_lines


def register(subparsers) -> None:
    from ..exits import EXIT_HELP
    r = subparsers.add_parser("run", help="one closed-loop run (default: the paper's experiment)", epilog=EXIT_HELP)
    add_config_args(r)
    r.add_argument("--method", choices=["l1", "l2", "l2-truncated"], help="shorthand for --set control.method=...")
    r.add_argument("--out", metavar="DIR", help="write DIR/summary.json, DIR/periods.csv and DIR/run.rrd "
                                                "(default out/<preset or file name>)")
    r.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording run.rrd")
    r.add_argument("--view", action="store_true", help="open the rerun viewer on the recording afterwards")
    r.add_argument("--capture", metavar="DIR", help="write every datagram of both directions, as sent and as "
                   "received, to DIR/{control,state}_{sent,received}.{tlog,pcapng} (MAVLink telemetry logs and "
                   "IPv4/UDP packet captures, simulated time; needs channel.enabled = true)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from ..assemble import make_channel
    from ..loop import prepare, run
    from ..plant.errors import FmuError, UnfitModelError
    from ..record.files import write_periods, write_summary
    from ..record.writer import RecordingError
    cfg = config_from_args(args)
    if not args.no_rerun:
        from ..record.writer import prestart
        prestart()              # the recording's writer imports rerun while the run is prepared
    out = Path(args.out) if args.out else Path("out") / Path(cfg.source).stem
    channel = make_channel(cfg)
    if args.capture and not hasattr(channel, "capture"):
        print(f"cosim run {cfg.source}: --capture needs a network channel, and channel.enabled = false (the ideal "
              "channel sends no datagrams): add --set channel.enabled=true (nothing written)", file=sys.stderr)
        return 2
    probing = work_progress("identifying the plant", "probe period", args.quiet)
    try:   # every check that can be made before the run, before any file is written
        setup = prepare(cfg, progress=probing)
    except (FmuError, UnfitModelError) as err:
        print(f"cosim run {cfg.source}: verdict failed before the first period (nothing written)\n  {err}",
              file=sys.stderr)
        return 1
    finally:
        if probing:
            probing.close()
    progress = period_progress(cfg["sim.periods"], args.quiet)
    open_loop = LaterProgress("open loop (u = 0) for the verdict", "period", args.quiet)
    recorder = None
    if not args.no_rerun:
        from ..record.recorder import Recorder
        out.mkdir(parents=True, exist_ok=True)
        recorder = Recorder(out / "run.rrd", cfg, channel=channel)
    recording_failed = None
    if args.capture:
        from channel.capture import LinkCapture
        channel.capture = LinkCapture(args.capture)
    try:
        result = run(cfg, channel=channel, progress=progress.update_to if progress else None,
                     on_period=recorder.period if recorder else None, setup=setup, keep="scalars",
                     verdict_progress=open_loop)
        if recorder:                   # hand it all over: the writer closes run.rrd while this process goes on
            recorder.finish(result, channel, wait=False)
    except BaseException:              # the run stopped: the file keeps what was recorded, closed now
        if recorder:
            try:
                recorder.close()
            except RecordingError:
                pass
        raise
    finally:
        for bar in (progress, open_loop):
            if bar:
                bar.close()
        if args.capture:
            channel.capture.close()         # what was captured stays, also when the run stopped half-way
    if args.capture:
        result.extra["capture"] = {"directory": str(args.capture), "files": channel.capture.counts()}
    s = result.summary()
    print(f"cosim run {cfg.source}: method {cfg['control.method']}, plant {cfg['plant.model']}"
          f"{'' if cfg['plant.model'] == 'exact' else ' (' + cfg['plant.interface'] + ')'}, "
          f"{result.periods}/{cfg['sim.periods']} periods — verdict {result.verdict}")
    if result.message:
        print(f"  {result.message}")
    if result.periods:
        for line in metric_lines(s, cfg):
            print(f"  {line}")
        print(f"  controller          {s['controller_median_us']:.1f} µs median per period")
        timing = s.get("timing")
        if timing and (timing["periods_delayed"] or timing["periods_not_arrived"]):
            d = timing["actuation_delay_s"]
            when = (f"θ̂[k] took over {d['mean']:.4g} s after kT on average (max {d['max']:.4g} s)"
                    if d["mean"] is not None else "no θ̂[k] arrived in its period")
            played = ("a buffered plan's entry or channel.dropout = " if s.get("plan") else "channel.dropout = ") \
                + cfg["channel.dropout"]
            print(f"  actuation           {when}; {timing['periods_delayed']} periods delayed, "
                  f"{timing['periods_not_arrived']} without θ̂ ({played})")
        for line in result.extra.get("report_lines", []):
            print(f"  {line}")
    ident = s.get("identification")
    if ident:
        known = f", G error vs (A, b, c, d) {ident['G_error']:.2g}" if ident.get("G_error") is not None else ""
        print(f"  identified model    G, H probed from the FMU ({ident['probes']} probe periods): superposition "
              f"residual {ident['superposition']:.2g}, scaling residual {ident['scaling']:.2g}{known}")
    periods_csv = write_periods(result, out)
    if recorder:
        try:
            recorder.close()           # run.rrd complete (the summary below says what it cost)
        except RecordingError as err:  # the run completed; only its recording could not be written
            recording_failed = err
    if recorder and not recording_failed:
        result.extra["recording"] = {"path": str(out / "run.rrd"), "bytes": (out / "run.rrd").stat().st_size,
                                     "signal_points_per_period": len(recorder.signal_idx),
                                     "run_process_s": recorder.overhead_s,
                                     "writer": recorder.sink.status()}
    paths = {"summary": write_summary(result, out), "periods": periods_csv}
    if recording_failed:
        print(f"  warning: {recording_failed}", file=sys.stderr)
    elif recorder:
        paths["recording"] = out / "run.rrd"
    print("  wrote " + ", ".join(str(p) for p in paths.values()))
    if args.capture:
        counts = channel.capture.counts()
        print(f"  captured {counts['control_sent']['datagrams']} control and {counts['state_sent']['datagrams']} "
              f"state datagrams as sent and as received in {args.capture}/ (.tlog and .pcapng; README: The wire "
              "in standard tools)")
    if args.view and recorder:
        from ..record.viewer import view
        view(paths["recording"])
    from ..exits import exit_status
    return exit_status([result.verdict])
