"""``cosim frame``: exactly what goes on the wire for θ[k] — each MAVLink frame in hex with its fields; with
``control.horizon`` > 1, period k's plan (SPARSE_PLAN).

    cosim frame [PRESET | FILE.toml] [--k 50 | --theta JSON]
"""
from __future__ import annotations

import json

from ..config import ConfigError
from .args import add_config_args, config_from_args


def register(subparsers) -> None:
    f = subparsers.add_parser("frame", help="show a frame's layout (hex with fields) for θ[k] of a run or a given vector")
    add_config_args(f)
    f.add_argument("--k", type=int, default=50, help="period whose θ[k] is encoded (exact-path run; default 50)")
    f.add_argument("--theta", metavar="JSON", help="encode this real-basis vector instead, e.g. '[0, 1.5, 0, ...]'")
    f.set_defaults(func=cmd_frame)


def cmd_frame(args) -> int:
    """Show exactly what goes on the wire for θ[k] of a run (or a vector given on the command line)."""
    import numpy as np
    from channel.codec import entropy_bound_bits, index_bits, index_space
    from channel.layout import format_layout
    from ..loop import run
    from ..network.channel import NetworkChannel
    cfg = config_from_args(args)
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
        if cfg["control.horizon"] > 1:             # the plan of period k, replayed from the run's states
            theta = _plan_of(cfg, result, args.k)
    section = {k: v for k, v in cfg.section("channel").items() if k != "enabled"}
    N = theta.shape[-1]
    channel = NetworkChannel.from_config(section, N, kind, cfg["sim.period"], cfg["sim.seed"])
    from channel.codec import encode
    packet = encode(theta, kind, channel.codec)
    n = index_space(N, kind) * packet.horizon
    n_values = packet.data_bits - index_bits(packet.index_coding, n, packet.n_support)
    what = f"θ[{args.k}]" if packet.horizon == 1 else f"the plan Θ[{args.k}] of H = {packet.horizon} periods"
    print(f"{what} ({kind} basis, N = {N}): {packet.n_support} of {n} groups sent, index coding "
          f"{packet.index_coding} ({index_bits(packet.index_coding, n, packet.n_support)} bits), values "
          f"{packet.value_coding} ({n_values} bits), payload {packet.data_bits} bits; bound ⌈log2 C(n,s)⌉ + V·b = "
          f"{entropy_bound_bits(n, packet.n_support, 0) + n_values} with b = {packet.value_bits}"
          + (f"; dropped by the budget: {list(packet.dropped)}" if packet.dropped else ""))
    for i, frame in enumerate(channel.transmitter.control_frames(args.k, packet)):
        print(f"\nframe {i}: " + format_layout(frame))
    return 0


def _plan_of(cfg, result, k: int):
    """Θ[k] as the run's controller made it: the controller replayed on the run's states x[0..k]."""
    from ..control.controller import Controller
    from ..loop import prepare
    setup = prepare(cfg.replace(**{"plant.model": "exact"}))
    setup.plant.close()
    ctrl = Controller(setup.model, setup.settings, setup.reference, cfg["sim.seed"])
    for j in range(k + 1):
        plan = ctrl.plan(j, result.x[j])
    return plan
