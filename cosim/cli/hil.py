"""``cosim hil``: controller and plant as separate processes over a UDP link (``cosim.hil.orchestrator``).

    cosim hil [CONFIG] [--set ...] [--time-scale S] [--deadline S] [--out DIR] [--mirror HOST:PORT] [--insecure]

Frames are signed with a fresh per-run key unless ``--insecure``; exit code 0 only for verdict ok with
every period run, 130 when interrupted, 1 otherwise (failed, degraded, unstable — the reason is printed).
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from ..config import ConfigError
from ..hil.orchestrator import HilError, hil_settings, run_hil
from .args import add_config_args, config_from_args
from .report import metric_lines


def register(subparsers) -> None:
    h = subparsers.add_parser("hil", help="controller and plant as separate processes over a UDP link")
    add_config_args(h)
    h.add_argument("--time-scale", type=float, default=None, help="hil.time_scale (1 = real time; default 1)")
    h.add_argument("--deadline", type=float, default=None, help="hil.deadline_s wall-clock allowance (default 0.01)")
    h.add_argument("--plant-port", type=int, default=None, help="hil.plant_port (default 0 = ephemeral)")
    h.add_argument("--controller-port", type=int, default=None, help="hil.controller_port")
    h.add_argument("--link-port", type=int, default=None, help="hil.link_port (the forwarder)")
    h.add_argument("--state-link", choices=["direct", "forwarder"], default=None, help="hil.state_link")
    h.add_argument("--mirror", metavar="HOST:PORT", help="copy every frame to a watcher (pymavlink.mavutil)")
    h.add_argument("--out", metavar="DIR", help="run directory (default ./hil-YYYYmmdd-HHMMSS)")
    h.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording run.rrd")
    h.add_argument("--insecure", action="store_true", help="send unsigned frames (default: signed with a fresh "
                   "per-run key; anyone who can reach an unsigned node's port can steer it)")
    h.add_argument("--quiet", action="store_true")
    h.set_defaults(func=cmd_hil, config_json=None)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_hil(args) -> int:
    try:
        cfg = config_from_args(args)
        hs = hil_settings(cfg, {"hil.time_scale": args.time_scale, "hil.deadline_s": args.deadline,
                                          "hil.plant_port": args.plant_port, "hil.controller_port":
                                          args.controller_port, "hil.link_port": args.link_port,
                                          "hil.state_link": args.state_link})
        hs["insecure"] = args.insecure
        if args.insecure and cfg["channel.signing_key_file"]:
            raise ConfigError("--insecure contradicts channel.signing_key_file: give one of them")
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
        result = run_hil(cfg, out, hs, mirror=args.mirror, quiet=args.quiet, record=not args.no_rerun)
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
    if result.verdict == "interrupted":
        return 130
    # 'poor' is a finding about the controller, not about the HIL run: exit 0 as for cosim run
    return 0 if result.verdict in ("ok", "poor") and h["periods"] == cfg["sim.periods"] else 1
