"""``cosim hil``: controller and plant as separate processes over a UDP link (``cosim.hil.orchestrator``).

    cosim hil [CONFIG] [--set ...] [--time-scale S] [--deadline S] [--out DIR] [--mirror HOST:PORT] [--insecure]
    cosim hil --fleet SPEC.toml [--time-scale S] [--deadline S] [--out DIR] [--no-alone] [--insecure]

``--fleet``: every loop of a fleet spec (``cosim fleet``) as its own plant and controller processes, all
frames through one forwarder applying the spec's medium (``cosim.hil.fleet``).

Frames are signed with a fresh per-run key unless ``--insecure``; exit code 0 only for verdict ok with
every period run, 130 when interrupted, 1 otherwise (failed, degraded, unstable — the reason is printed).
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from ..config import ConfigError
from .args import LaterProgress, add_config_args, config_from_args


def register(subparsers) -> None:
    from ..exits import EXIT_HELP
    h = subparsers.add_parser("hil", help="controller and plant as separate processes over a UDP link",
                              epilog=EXIT_HELP)
    add_config_args(h)
    h.add_argument("--time-scale", type=float, default=None, help="hil.time_scale (1 = real time; default 1)")
    h.add_argument("--deadline", type=float, default=None, help="hil.deadline_s wall-clock allowance (default 0.01)")
    h.add_argument("--plant-port", type=int, default=None, help="hil.plant_port (default 0 = ephemeral)")
    h.add_argument("--controller-port", type=int, default=None, help="hil.controller_port")
    h.add_argument("--link-port", type=int, default=None, help="hil.link_port (the forwarder)")
    h.add_argument("--state-link", choices=["direct", "forwarder"], default=None, help="hil.state_link")
    h.add_argument("--mirror", metavar="HOST:PORT", help="copy every frame to a watcher (pymavlink.mavutil)")
    h.add_argument("--capture", metavar="DIR", help="every datagram as sent and as received, each node its own two "
                   "sides, to DIR/{control,state}_{sent,received}.{tlog,pcapng} (wall-clock time; the senders' "
                   "files commented with the fates the receivers' show)")
    h.add_argument("--fleet", metavar="SPEC.toml", help="run a fleet spec (see `cosim fleet --help`): a plant and a "
                   "controller process per loop, every frame through one forwarder applying the spec's medium")
    h.add_argument("--no-alone", action="store_true", help="--fleet: skip each loop's run alone on an ideal link "
                   "(the reference of the relative RMS)")
    h.add_argument("--out", metavar="DIR", help="run directory (default ./hil-YYYYmmdd-HHMMSS)")
    h.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording run.rrd")
    h.add_argument("--insecure", action="count", default=0, help="send unsigned frames (default: signed with a fresh "
                   "per-run key; anyone who can reach an unsigned node's port can steer it). With a codec whose "
                   "packets can take several fragments, give it twice: unsigned reassembly can be poisoned from the "
                   "controller's address (README: what unsigned mode withstands)")
    h.add_argument("--quiet", action="store_true")
    h.set_defaults(func=cmd_hil, config_json=None)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_hil(args) -> int:
    if args.fleet:
        return cmd_hil_fleet(args)
    from ..hil.orchestrator import HilError, hil_settings, run_hil
    from .report import metric_lines
    try:
        cfg = config_from_args(args)
        hs = hil_settings(cfg, {"hil.time_scale": args.time_scale, "hil.deadline_s": args.deadline,
                                          "hil.plant_port": args.plant_port, "hil.controller_port":
                                          args.controller_port, "hil.link_port": args.link_port,
                                          "hil.state_link": args.state_link})
        hs["insecure"] = bool(args.insecure)
        if args.insecure and (cfg["channel.signing_key_file"] or cfg["channel.signing_passphrase_file"]):
            raise ConfigError("--insecure contradicts channel.signing_key_file / signing_passphrase_file: give one")
        if args.insecure == 1:
            from ..network.settings import codec_config, worst_fragments
            frags = worst_fragments(cfg.n_coeffs, cfg["basis.kind"], codec_config(cfg.section("channel")),
                                    cfg["control.horizon"])
            if frags > 1:
                raise ConfigError(f"--insecure with a codec whose packets can take up to {frags} fragments: unsigned, "
                                  "anyone who can send from the controller's address (a raw socket on the host) can "
                                  "poison their reassembly. Sign the frames (drop --insecure), cap the packet to one "
                                  "frame (channel.budget_bits ≤ 1880), or give --insecure twice to run it anyway")
    except ConfigError as e:
        print(f"cosim: configuration error: {e}", file=sys.stderr)
        return 2
    if cfg["control.delay_compensation"] == "measured":
        print("cosim: configuration error: control.delay_compensation = 'measured' needs the actuation delays, "
              "which the HIL controller node does not receive (PLANT_STATE carries k and x only): use 'fixed' with "
              "control.delay_s", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(time.strftime("hil-%Y%m%d-%H%M%S"))
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        open_loop = LaterProgress("open loop (u = 0) for the verdict", "period", args.quiet)
        try:
            result = run_hil(cfg, out, hs, mirror=args.mirror, quiet=args.quiet, record=not args.no_rerun,
                             capture=Path(args.capture) if args.capture else None, verdict_progress=open_loop)
        finally:
            open_loop.close()
    except HilError as e:
        print(f"cosim hil: error: {e}", file=sys.stderr)
        return 2
    s, h = result.summary(), result.extra["hil"]
    print(f"cosim hil {cfg.source}: method {cfg['control.method']}, plant {cfg['plant.model']}, "
          f"{result.periods}/{cfg['sim.periods']} periods — verdict {result.verdict}")
    if result.message:
        print(f"  {result.message}")
    if result.periods:
        for line in metric_lines(s, cfg):
            print(f"  {line}")
    for line in result.extra["report_lines"]:
        print(f"  {line}")
    rrd = f", {out / 'run.rrd'}" if (out / 'run.rrd').exists() else ""
    print(f"  wrote {out / 'summary.json'}, {out / 'periods.csv'}{rrd} (records: plant.jsonl, controller.jsonl)")
    from ..exits import exit_status
    if result.verdict != "interrupted" and h["periods"] != cfg["sim.periods"]:
        return exit_status(["failed"])             # the run did not reach its last period
    return exit_status([result.verdict])


def cmd_hil_fleet(args) -> int:
    from ..fleet import read_spec, report_lines
    from ..hil.fleet import exit_code, hil_rows, run_hil_fleet
    from ..hil.orchestrator import HilError, hil_settings
    from .fleet import write_fleet
    flags = {"hil.time_scale": args.time_scale, "hil.deadline_s": args.deadline}
    given = [f for f, v in (("CONFIG", args.config), ("--set", args.set), ("--mirror", args.mirror),
                            ("--capture", args.capture),
                            ("--plant-port", args.plant_port), ("--controller-port", args.controller_port),
                            ("--link-port", args.link_port), ("--state-link", args.state_link)) if v]
    try:
        if given:
            raise ConfigError(f"--fleet takes its loops from the spec: {', '.join(given)} cannot be given with it "
                              "(set a loop's keys in its [[loop]] table; ports are ephemeral)")
        spec = read_spec(args.fleet)
        settings = []
        for lp in spec.loops:
            hs = hil_settings(lp.config, flags)
            hs["insecure"] = bool(args.insecure)
            if args.insecure and (lp.config["channel.signing_key_file"] or lp.config["channel.signing_passphrase_file"]):
                raise ConfigError(f"[[loop]] {lp.index}: --insecure contradicts its channel.signing_key_file")
            settings.append(hs)
        out = Path(args.out) if args.out else Path(time.strftime("hil-fleet-%Y%m%d-%H%M%S"))
        out.mkdir(parents=True, exist_ok=True)
        signal.signal(signal.SIGTERM, _raise_interrupt)
        fr = run_hil_fleet(spec, out, settings, quiet=args.quiet, alone=not args.no_alone)
    except ConfigError as e:                    # a FleetSpecError too
        print(f"cosim: configuration error: {e}", file=sys.stderr)
        return 2
    except HilError as e:
        print(f"cosim hil --fleet: error: {e}", file=sys.stderr)
        return 2
    s, wrote = write_fleet(fr, out, {"hil": hil_rows(fr)})
    if not args.no_rerun:
        from ..record.fleet import replay
        from ..record.writer import RecordingError
        try:
            replay(fr, out / "fleet.rrd")
            wrote.append(out / "fleet.rrd")
        except RecordingError as err:
            print(f"  warning: {err}", file=sys.stderr)
    for line in report_lines(s):
        print(line)
    for row in s["hil"]:
        lat = row["latency_median_s"]
        print(f"  {row['name']}: {row['deadline_misses']} deadline misses of {row['periods']} periods, round trip "
              f"median {'n/a' if lat is None else f'{lat * 1e3:.3g} ms'}, {'signed' if row['signed'] else 'UNSIGNED'}"
              + "".join(f"; problem: {p.splitlines()[0]}" for p in row["problems"]))
    print(f"  wrote {', '.join(str(p) for p in wrote)} (each loop's run directory under {out / 'loops'})")
    return exit_code(fr)
