"""``cosim stability``: the spectral radius of the L2 loop against μ₂ on both grids, and where it crosses 1.

    cosim stability [PRESET | FILE.toml] [--set ...] [--out DIR]
"""
from __future__ import annotations

import json
from pathlib import Path

from .args import add_config_args, config_from_args


def register(subparsers) -> None:
    s = subparsers.add_parser("stability", help="spectral radius of the L2 loop against μ₂, both grids")
    add_config_args(s)
    s.add_argument("--out", metavar="DIR", help="write DIR/stability.json and DIR/stability.png")
    s.set_defaults(func=cmd_stability)


def cmd_stability(args) -> int:
    import numpy as np
    from ..studies.stability import L2LoopMap, critical_mu2, plot_radius, radius_curve
    cfg = config_from_args(args)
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
    return 0
