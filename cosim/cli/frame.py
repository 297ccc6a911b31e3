"""``cosim frame``: exactly what goes on the wire for θ[k] — each MAVLink frame in hex with its fields; with
``control.horizon`` > 1, period k's plan (SPARSE_PLAN).

    cosim frame [PRESET | FILE.toml] [--k 50 | --theta JSON] [--explain [--figure FILE.svg|png]]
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
    f.add_argument("--explain", action="store_true",
                   help="label every bit of each frame: header, fields, index code, each value, padding, CRC, "
                        "signature; with the bits each part takes")
    f.add_argument("--figure", metavar="FILE", help="with --explain: draw the frames' bits to FILE (.svg or .png)")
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
    frames = channel.transmitter.control_frames(args.k, packet)
    if args.figure and not args.explain:
        raise ConfigError("--figure draws the --explain table: add --explain")
    from channel.framing import CHUNK_BYTES, PLAN_CHUNK_BYTES
    from channel.layout import bit_layout, explain_lines
    layouts = []
    for i, frame in enumerate(frames):
        print(f"\nframe {i}: " + format_layout(frame))
        if args.explain:
            spans = bit_layout(frame, packet, i, CHUNK_BYTES if packet.horizon == 1 else PLAN_CHUNK_BYTES)
            layouts.append((frame, spans))
            print(f"\nframe {i}, bit by bit:")
            print("\n".join(explain_lines(spans, len(frame))))
    if args.figure:
        path = draw_bits(layouts, args.figure, f"{what}: {packet.data_bits} payload bits")
        print(f"\nwrote {path}")
    return 0


#: a colour per part of a frame (channel.layout.PARTS)
PART_COLOURS = {"header": "#9e9e9e", "field": "#c7c7c7", "index": "#1f77b4", "value": "#2ca02c",
                "padding": "#f0f0f0", "truncated": "#ffffff", "crc": "#ff7f0e", "signature": "#9467bd"}


def draw_bits(layouts, path, title: str):
    """The frames' bits as rows of 64, coloured by part, byte boundaries drawn; returns the path written."""
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle
    path = Path(path)
    if path.suffix.lower() not in (".svg", ".png"):
        raise ConfigError(f"--figure {path}: expected a .svg or .png file name")
    width = 64
    rows = sum(-(-8 * len(f) // width) + 1 for f, _ in layouts)
    fig, ax = plt.subplots(figsize=(12, 0.22 * rows + 1.4))
    y = 0
    for i, (frame, spans) in enumerate(layouts):
        ax.text(-1, y + 0.5, f"frame {i}", ha="right", va="center", fontsize=8)
        for s in spans:
            bit = s.start
            while bit < s.start + s.bits:               # a span may wrap over rows
                r, c = divmod(bit, width)
                n = min(s.start + s.bits - bit, width - c)
                ax.add_patch(Rectangle((c, y + r), n, 1, facecolor=PART_COLOURS[s.part], edgecolor="white", lw=0.6))
                if n >= 6 and s.part in ("index", "value"):
                    ax.text(c + n / 2, y + r + 0.5, s.name.replace("θ ", "").replace("enumerative ", ""),
                            ha="center", va="center", fontsize=5)
                bit += n
        nrows = -(-8 * len(frame) // width)
        for b in range(0, width + 1, 8):
            ax.plot([b, b], [y, y + nrows], color="black", lw=0.3)
        y += nrows + 1
    ax.set_xlim(-8, width)
    ax.set_ylim(y, -0.5)
    ax.set_xticks(range(0, width + 1, 8))
    ax.set_yticks([])
    ax.set_xlabel("bit within a row of 8 bytes (MSB first)")
    ax.set_title(title, fontsize=9, pad=22)
    ax.legend(handles=[Patch(facecolor=c, label=p) for p, c in PART_COLOURS.items() if p != "truncated"], ncol=7,
              fontsize=7,
              loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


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
