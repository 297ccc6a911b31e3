"""``cosim`` command line: run the paper's experiment and its analyses.

    cosim run [PRESET | FILE.toml] [--method l1|l2|l2-truncated] [--set key=value ...] [--out DIR] [--view]
    cosim view DIR      open the rerun viewer on a finished run
    cosim stability [PRESET | FILE.toml] [--set ...] [--out DIR]
    cosim frame [PRESET | FILE.toml] [--k 50 | --theta JSON]   the wire layout of θ[k]'s frames
    cosim hil [PRESET | FILE.toml] [--time-scale S]    controller and plant as processes over UDP
    cosim node plant|controller ...                    one node of a HIL run
    cosim figures --out DIR [--fmu]                     the paper's Figs. 2-4 (PNG + CSV)
    cosim reproduce [--out docs/reproduction.md]       check each numerical claim of the paper
    cosim probe FILE.fmu [--identify]                  an FMU's interface (and identified model)
    cosim keys          every configuration key with its default and meaning
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config import PRESETS, SCHEMA, Config, ConfigError, parse_assignment, resolve


def _config_from_args(args) -> Config:
    overrides = dict(parse_assignment(s) for s in (args.set or []))
    if getattr(args, "method", None):
        overrides["control.method"] = args.method
    source = args.config
    if source is not None and (source.endswith(".toml") or Path(source).is_file()):
        return resolve(preset=None, file=source, overrides=overrides)
    return resolve(preset=source or "paper", overrides=overrides)


def _add_config_args(p: argparse.ArgumentParser):
    p.add_argument("config", nargs="?", default=None,
                   help=f"a preset ({', '.join(PRESETS)}; default paper) or a TOML config file")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", action="extend",
                   help="override any config key, e.g. --set control.mu=0.01 plant.model=exact "
                        "(values are TOML: numbers, \"strings\", [lists]; `cosim keys` lists the keys)")


def cmd_run(args) -> int:
    from ..loop import make_channel, run
    from ..record.files import write_run
    cfg = _config_from_args(args)
    out = Path(args.out) if args.out else Path("out") / Path(cfg.source).stem
    channel = make_channel(cfg)
    progress = _progress(cfg["sim.periods"], args.quiet)
    recorder = None
    if not args.no_rerun:
        from ..record.recorder import Recorder
        out.mkdir(parents=True, exist_ok=True)
        recorder = Recorder(out / "run.rrd", cfg, channel=channel)
    try:
        result = run(cfg, channel=channel, progress=progress.update_to if progress else None,
                     on_period=recorder.period if recorder else None)
        if recorder:
            recorder.finish(result, channel)
    finally:
        if recorder:
            recorder.close()
        if progress:
            progress.close()
    s = result.summary()
    print(f"cosim run {cfg.source}: method {cfg['control.method']}, plant {cfg['plant.model']}"
          f"{'' if cfg['plant.model'] == 'exact' else ' (' + cfg['plant.interface'] + ')'}, "
          f"{result.periods}/{cfg['sim.periods']} periods — verdict {result.verdict}")
    if result.message:
        print(f"  {result.message}")
    if result.periods:
        print(f"  RMS error           {s['rms_error']:.6g}")
        print(f"  average sparsity    {s['average_sparsity']:.3f} of {cfg.n_coeffs} "
              f"(‖θ‖₀ counts {cfg['metrics.nonzero_count']})")
        print(f"  controller          {s['controller_median_us']:.1f} µs median per period")
        for line in result.extra.get("report_lines", []):
            print(f"  {line}")
    ident = s.get("identification")
    if ident:
        known = f", G error vs (A, b, c, d) {ident['G_error']:.2g}" if ident.get("G_error") is not None else ""
        print(f"  identified model    G, H probed from the FMU ({ident['probes']} probe periods): superposition "
              f"residual {ident['superposition']:.2g}, scaling residual {ident['scaling']:.2g}{known}")
    paths = write_run(result, out)
    if recorder:
        paths["recording"] = out / "run.rrd"
    print("  wrote " + ", ".join(str(p) for p in paths.values()))
    if args.view and recorder:
        from ..record.recorder import view
        view(paths["recording"])
    return 0 if result.verdict != "failed" else 1


def cmd_view(args) -> int:
    from ..record.recorder import view
    path = Path(args.dir)
    rrd = path if path.suffix == ".rrd" else path / "run.rrd"
    if not rrd.is_file():
        print(f"cosim view: no recording at {rrd} (run `cosim run --out {path}` first)", file=sys.stderr)
        return 2
    view(rrd, wait=True)
    return 0


def cmd_stability(args) -> int:
    import numpy as np
    from ..studies.stability import L2LoopMap, critical_mu2, radius_curve
    cfg = _config_from_args(args)
    mus = np.logspace(-6, -1, 121)
    curves, report = {}, {}
    for grid in ("closed", "open"):
        loop = L2LoopMap(cfg, grid)
        crossings = critical_mu2(loop)
        curves[grid] = radius_curve(loop, mus)
        report[grid] = crossings
        where = ", ".join(f"μ₂ = {m:.6g}" for m in crossings) or "none in [1e-8, 1e2]"
        print(f"grid {grid:6s}: ρ(F) crosses 1 at {where}  (ρ(F) at μ₂ = {cfg['control.mu2']:g}: "
              f"{loop.spectral_radius(cfg['control.mu2']):.4f})")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "stability.json").write_text(json.dumps({"crossings": report, "dac": cfg["dac.kind"],
                                                       "steps_per_period": cfg["sim.steps_per_period"]}, indent=2))
        _plot_stability(mus, curves, report, out / "stability.png")
        print(f"wrote {out / 'stability.json'}, {out / 'stability.png'}")
    return 0


def _plot_stability(mus, curves, crossings, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for grid, rho in curves.items():
        ax.loglog(mus, rho, label=f"grid {grid}")
        for m in crossings[grid]:
            ax.axvline(m, ls=":", color=ax.lines[-1].get_color())
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("μ₂")
    ax.set_ylabel("spectral radius ρ(F)")
    ax.set_title("L2-optimal loop: x[k+1] = F x[k] + g")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_frame(args) -> int:
    """Show exactly what goes on the wire for θ[k] of a run (or a vector given on the command line)."""
    import numpy as np
    from channel.codec import entropy_bound_bits, index_bits, index_space
    from channel.layout import format_layout
    from ..loop import run
    from ..network.channel import NetworkChannel
    cfg = _config_from_args(args)
    if args.theta:
        theta = np.array(json.loads(args.theta), dtype=float)
        kind = "real"
        if theta.size != cfg.n_coeffs:
            raise ConfigError(f"--theta has {theta.size} entries; the real basis of basis.harmonics = "
                              f"{cfg['basis.harmonics']} has N = {cfg.n_coeffs}")
    else:
        result = run(cfg.replace(**{"sim.periods": args.k + 1, "plant.model": "exact", "channel.enabled": False}))
        if result.periods <= args.k:
            raise ConfigError(f"the run ended at period {result.periods} ({result.verdict}) before k = {args.k}")
        theta, kind = result.theta[args.k], cfg["basis.kind"]
    section = {k: v for k, v in cfg.section("channel").items() if k != "enabled"}
    channel = NetworkChannel.from_config(section, theta.size, kind, cfg["sim.period"], cfg["sim.seed"])
    from channel.codec import encode
    packet = encode(theta, kind, channel.codec)
    n = index_space(theta.size, kind)
    n_values = packet.data_bits - index_bits(packet.index_coding, n, packet.n_support)
    print(f"θ[{args.k}] ({kind} basis, N = {theta.size}): {packet.n_support} of {n} groups sent, index coding "
          f"{packet.index_coding} ({index_bits(packet.index_coding, n, packet.n_support)} bits), values "
          f"{packet.value_coding} ({n_values} bits), payload {packet.data_bits} bits; bound ⌈log2 C(n,s)⌉ + V·b = "
          f"{entropy_bound_bits(n, packet.n_support, 0) + n_values} with b = {packet.value_bits}"
          + (f"; dropped by the budget: {list(packet.dropped)}" if packet.dropped else ""))
    for i, frame in enumerate(channel.transmitter.control_frames(args.k, packet)):
        print(f"\nframe {i}: " + format_layout(frame))
    return 0


def cmd_keys(args) -> int:
    width = max(map(len, SCHEMA))
    for key, spec in SCHEMA.items():
        print(f"{key:{width}s}  {json.dumps(spec.default):28s}  {spec.help}")
    return 0


def _progress(total: int, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    class Bar(tqdm):
        def update_to(self, k):
            self.update(k + 1 - self.n)
    return Bar(total=total, unit="period", desc="closed loop", leave=False)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description="Co-simulation of networked feedback control with "
                                "sparse, compressed control packets (Nagahara et al., compressive sampling).")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="one closed-loop run (default: the paper's experiment)")
    _add_config_args(r)
    r.add_argument("--method", choices=["l1", "l2", "l2-truncated"], help="shorthand for --set control.method=...")
    r.add_argument("--out", metavar="DIR", help="write DIR/summary.json, DIR/periods.csv and DIR/run.rrd "
                                                "(default out/<preset or file name>)")
    r.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording run.rrd")
    r.add_argument("--view", action="store_true", help="open the rerun viewer on the recording afterwards")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    v = sub.add_parser("view", help="open the rerun viewer on a finished run (DIR or DIR/run.rrd)")
    v.add_argument("dir", metavar="DIR")
    v.set_defaults(func=cmd_view)
    s = sub.add_parser("stability", help="spectral radius of the L2 loop against μ₂, both grids")
    _add_config_args(s)
    s.add_argument("--out", metavar="DIR", help="write DIR/stability.json and DIR/stability.png")
    s.set_defaults(func=cmd_stability)
    f = sub.add_parser("frame", help="show a frame's layout (hex with fields) for θ[k] of a run or a given vector")
    _add_config_args(f)
    f.add_argument("--k", type=int, default=50, help="period whose θ[k] is encoded (exact-path run; default 50)")
    f.add_argument("--theta", metavar="JSON", help="encode this real-basis vector instead, e.g. '[0, 1.5, 0, ...]'")
    f.set_defaults(func=cmd_frame)
    k = sub.add_parser("keys", help="list every configuration key")
    k.set_defaults(func=cmd_keys)
    from ..hil import orchestrator as hil
    from ..studies import figures, reproduce
    from . import probe
    probe.register(sub)
    figures.register(sub)
    reproduce.register(sub)
    hil.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from ..plant.build import FmuBuildError
    from ..plant.fmu import FmuSetupError
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"cosim: configuration error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, FmuSetupError, FmuBuildError) as e:
        print(f"cosim: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `cosim ... | head`: the reader left; the run's files are written
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
