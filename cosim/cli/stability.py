"""``cosim stability``: the spectral radius of the L2 loop against μ₂ on both grids, and where it crosses 1;
with ``--method l1`` the certified sufficient condition of the ℓ1 loop (``cosim.studies.stability.l1``).

    cosim stability [PRESET | FILE.toml] [--set ...] [--out DIR] [--method l2 | l1] [--delay]
    cosim stability [PRESET | FILE.toml] [--set ...] --horizon H --max-dropouts D [D ...] [--max-length L]

``--max-dropouts``: the L2 (packetized predictive) loop under every pattern of at most D consecutive packet
losses — bounds on the joint spectral radius and the verdict (``cosim.studies.stability.dropouts``).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from .args import add_config_args, config_from_args


def register(subparsers) -> None:
    s = subparsers.add_parser("stability", help="spectral radius of the L2 loop against μ₂, both grids; "
                                                 "--method l1: the ℓ1 loop's certified stability margin")
    add_config_args(s)
    s.add_argument("--method", choices=("l2", "l1"), default="l2",
                   help="l2 (default): ρ(F) of the linear L2 loop against μ₂; l1: the certified sufficient "
                        "condition of the ℓ1 loop for this configuration (its margin, verdict and assumptions)")
    s.add_argument("--out", metavar="DIR", help="write DIR/stability.json and DIR/stability.png (with --delay "
                                                "also DIR/stability_delay.csv and .png)")
    s.add_argument("--delay", action="store_true",
                   help="the loop with an actuation delay d: ρ against d (knots) at control.mu2, without and with "
                        "compensation (control.delay_window, channel.dropout), and on a μ₂ × d grid")
    s.add_argument("--horizon", type=int, metavar="H", help="control.horizon: the plan length (packetized "
                   "predictive control); default the configuration's")
    s.add_argument("--max-dropouts", type=int, nargs="+", metavar="D",
                   help="the L2 loop under every pattern of at most D consecutive losses (the plant plays its "
                        "buffered plan, then channel.dropout): JSR bounds, the verdict, the worst pattern, replayed")
    s.add_argument("--max-length", type=int, metavar="L", help="--max-dropouts: the longest products enumerated "
                   "(default: as many as 200 000 products allow)")
    s.set_defaults(func=cmd_stability)


def cmd_stability(args) -> int:
    import numpy as np
    from ..studies.stability.l2 import L2LoopMap, critical_mu2, plot_radius, radius_curve
    cfg = config_from_args(args)
    if args.horizon is not None:
        from ..config import ConfigError
        try:
            cfg = cfg.replace(**{"control.horizon": args.horizon})
        except ConfigError as err:
            print(f"cosim stability: {err}", file=sys.stderr)
            return 2
    if args.max_dropouts is not None:
        if args.method == "l1" or args.delay:
            print("cosim stability: --max-dropouts bounds the linear L2 loop (the ℓ1 law is not linear per dropout "
                  "pattern: `cosim ppc` measures it); drop --method l1 / --delay", file=sys.stderr)
            return 2
        return dropout_report(cfg.replace(**{"control.method": "l2"}), args.max_dropouts, args.max_length,
                              Path(args.out) if args.out else None)
    if args.method == "l1":
        if args.delay:
            print("cosim stability: --delay is the L2 loop's delay study; the ℓ1 certificate assumes no delay "
                  "(θ[k] acts from kT on): drop one of --delay, --method l1", file=sys.stderr)
            return 2
        return l1_report(cfg, Path(args.out) if args.out else None)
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
        plot_radius(mus, curves, report, out / "stability.png")
        print(f"wrote {out / 'stability.json'}, {out / 'stability.png'}")
    if args.delay:
        delay_report(cfg, Path(args.out) if args.out else None)
    return 0


def dropout_report(cfg, dropouts: list[int], max_length: int | None, out: Path | None) -> int:
    """A line per D: the JSR bounds of the L2 loop's interval maps, the verdict, the worst cycle and its replay."""
    from ..studies.stability.dropouts import bounds, interval_maps, replay
    if any(d < 0 for d in dropouts) or (max_length is not None and max_length < 1):
        print("cosim stability: --max-dropouts must be >= 0 and --max-length >= 1", file=sys.stderr)
        return 2
    H, rule = cfg["control.horizon"], cfg["channel.dropout"]
    print(f"cosim stability: the L2 loop (μ₂ = {cfg['control.mu2']:g}, H = {H}, channel.dropout = {rule}) under "
          "every pattern of at most D consecutive losses; ρ̂ = the joint spectral radius of the maps between arrivals")
    rows = []
    for d in dropouts:
        try:
            maps = interval_maps(cfg, d)
        except ValueError as err:
            print(f"cosim stability: {err}", file=sys.stderr)
            return 2
        b = bounds(maps, max_length)
        rep = replay(cfg, b.lower_product, cycles=12, x0=(1.0,) * len(cfg["plant.x0"]))
        rho_cycle = b.lower ** len(b.lower_product)
        print(f"  D = {d:<3d} {b.lower:.6g} ≤ ρ̂ ≤ {b.upper:.6g}  {b.verdict:15s}  worst cycle {b.pattern()} "
              f"(ρ = {rho_cycle:.6g} per cycle; the loop replayed grows {rep['growth_per_cycle']:.6g}×)  "
              f"[products up to length {b.max_length}, upper bound at length {b.upper_length}]")
        rows.append({"max_dropouts": d, "lower": b.lower, "upper": b.upper, "verdict": b.verdict,
                     "worst_cycle": b.pattern(), "rho_cycle": rho_cycle, "replay_growth": rep["growth_per_cycle"],
                     "max_length": b.max_length, "upper_length": b.upper_length, "products": b.products})
    if out:
        out.mkdir(parents=True, exist_ok=True)
        (out / "stability_dropouts.json").write_text(json.dumps({"horizon": H, "dropout": rule,
                                                                "mu2": cfg["control.mu2"], "rows": rows}, indent=1))
        print(f"wrote {out / 'stability_dropouts.json'}")
    return 0


def stable_set_words(intervals: list[tuple[int, int]], step: float, L: int, stride: int) -> str:
    """The stable set as knot intervals and the delays that switch there, rounded towards the stable side."""
    from ..studies.stability.delay import delay_range
    scanned = "" if stride == 1 else f" (every {stride}th knot scanned)"
    if not intervals:
        return f"unstable at every knot 0–{L}{scanned}"
    if intervals == [(0, L)]:
        return f"stable at every knot 0–{L} (every delay up to the whole period){scanned}"
    parts = []
    for lo, hi in intervals:
        d_lo, d_hi = delay_range(lo, hi, step)
        knots = f"knot {lo}" if lo == hi else f"knots {lo}–{hi}"
        parts.append(f"{knots} (d = 0)" if hi == 0 else f"{knots} (d ≤ {d_hi:g} s)" if lo == 0 else
                     f"{knots} ({d_lo:g} ≤ d ≤ {d_hi:g} s)")
    if len(parts) > 8:                                 # a comb of pockets: its ends, and how many
        parts = parts[:5] + [f"… {len(parts) - 7} more …"] + parts[-2:]
    n = sum(hi - lo + 1 for lo, hi in intervals) if stride == 1 else None
    count = f"{n} of the {L + 1} knots" if n is not None else "the scanned knots"
    return (f"stable on {count} in {len(intervals)} interval{'s' if len(intervals) > 1 else ''}: " + ", ".join(parts)
            + f"; unstable on the others{scanned}")


def delay_report(cfg, out: Path | None) -> dict:
    """ρ(F(μ₂, d)) of ``cosim.studies.stability.delay``: the curve at control.mu2 and a μ₂ × d grid."""
    import csv
    import numpy as np
    from ..studies.stability.delay import (DelayedL2LoopMap, largest_stable_delay, plot_radius_vs_delay,
                                           radius_vs_delay, stable_intervals)
    loop = DelayedL2LoopMap(cfg)
    L = cfg["sim.steps_per_period"]
    stride = max(1, L // 1000)
    knots = np.arange(0, L + 1, stride)                   # every knot up to L = 1000 (where the actuator switches)
    step = cfg["sim.period"] / L
    delays = knots * step
    mu2 = cfg["control.mu2"]
    curves, limits = {}, {}
    for label, comp in (("uncompensated", False), (f"compensated ({cfg['control.delay_window']} window)", True)):
        rho = radius_vs_delay(loop, mu2, knots, comp)
        curves[label], limits[label] = rho, largest_stable_delay(delays, rho)
        print(f"delay, {label:34s}: ρ(F) at μ₂ = {mu2:g} from {rho[0]:.4f} (d = 0) to {rho.max():.4f} (max); "
              + stable_set_words(stable_intervals(knots, rho), step, L, stride))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        mus = np.logspace(-5, 0, 11)
        grid_knots = knots[:: max(1, len(knots) // 40)]
        with (out / "stability_delay.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mu2", "delay_s", "rho_uncompensated", "rho_compensated"])
            for m in mus:
                for j in grid_knots:
                    w.writerow([f"{m:.6g}", f"{j * cfg['sim.period'] / L:.6g}",
                                f"{loop.spectral_radius(m, int(j), False):.6g}",
                                f"{loop.spectral_radius(m, int(j), True):.6g}"])
        plot_radius_vs_delay(out / "stability_delay.png", delays, curves, mu2)
        print(f"wrote {out / 'stability_delay.csv'}, {out / 'stability_delay.png'}")
    return {"mu2": mu2, "largest_stable_delay_s": limits,
            "stable_knots": {label: stable_intervals(knots, rho) for label, rho in curves.items()}}


def l1_report(cfg, out: Path | None) -> int:
    """The ℓ1 certificate of ``cosim.studies.stability.l1`` for ``cfg``, printed (and DIR/stability_l1.json)."""
    from ..studies.stability.l1 import L1LoopBound
    bound = L1LoopBound(cfg)
    periods = cfg["sim.periods"]
    c = bound.certify(draws=periods)
    s = bound.settings
    start = "warm start θ₀ = θ[k−1]" if s.start == "warm" else "cold start θ₀ = 0"
    print(f"ℓ1 loop ({cfg.source}): {c.verdict.upper()}  (certified margin 1 − ρ(M) = {c.margin:.4g} for the worst "
          "sample set; > 0 certifies)")
    print(f"  FISTA, T = {s.iterations} iteration{'s' if s.iterations > 1 else ''}, step 1/L ({s.step}), {start}: "
          f"‖δθ[k]‖ ≤ {c.gain.alpha:.4g}·‖(2/L)Φᵀδα‖ + {c.gain.theta if s.start == 'warm' else 0.0:.4g}·‖δθ[k−1]‖")
    print(f"  period map, ‖x‖ {c.norm}: a = ‖A_T‖ = {c.a:.4g}, γ = ‖Γ‖ = {c.gamma:.4g}, ρ(A_T) = {c.rho_open_loop:.4g}")
    print(f"  K = {s.samples} samples: c_S = ‖(2/L) Φ_Sᵀ U_S H‖ ≤ {c.c_worst:.4g} for every sample set "
          f"(≤ {c.c_draws_max:.4g} on this seed's {periods} draws)")
    print(f"  ρ(M), worst sample set: {c.rho_worst:.4g};  growth of ∏ M_S along seed {cfg['sim.seed']}'s draws: "
          f"{c.rho_draws:.4g} per period")
    print(f"  dead zone: θ[k] = 0 for ‖x[k]‖ < R = {c.dead_zone_radius:.4g} when r = 0 (μ = {s.mu:g})")
    e = c.envelope
    if e is not None:
        print(f"  along the draws, thresholds as a disturbance: the linear part's rate {e.rate:.4g} per period; "
              f"‖x[k]‖ ≤ E_k ≤ {e.bound.max():.4g} for k ≤ {periods} (reference alone {e.nominal.max():.4g}, "
              f"thresholds ≤ μ·{e.gain_mu.max():.4g})")
    for r in c.reasons:
        print(f"  - {r}")
    print("  assumptions:")
    for a in c.assumptions:
        print(f"  - {a}")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "stability_l1.json").write_text(json.dumps({"config": cfg.source, **c.as_dict()}, indent=2) + "\n")
        print(f"wrote {out / 'stability_l1.json'}")
    return 0
