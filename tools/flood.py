"""Availability of a signed `cosim hil` run under a spoofed flood (issue 27): forged, signed-looking
SPARSE_CONTROL frames (the controller's ids, a wrong key) sent from the link forwarder's own address to the
plant with a raw socket, at a chosen rate; prints the periods the run missed per rate.  Needs root.

    sudo .venv/bin/python tools/flood.py [--rates 0 2000 5000 10000 20000] [--periods 300] [--time-scale 50]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from channel.capture import ip_udp  # noqa: E402
from channel.codec import CodecConfig, encode  # noqa: E402
from channel.framing import FrameCodec  # noqa: E402


def free_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def spoof(stop: threading.Event, src_port: int, dst_port: int, rate: float, counter: list[int]) -> None:
    """``rate`` datagrams/s in bursts every 5 ms, from 127.0.0.1:src_port (forged) to the plant."""
    wrong = FrameCodec(1, 1, signing_key=os.urandom(32))
    theta = np.zeros(101, dtype=complex)
    theta[50], theta[55], theta[45] = 1.0, 0.5 + 0.5j, 0.5 - 0.5j
    frames = [ip_udp(("127.0.0.1", src_port), ("127.0.0.1", dst_port),
                     wrong.control_frames(k, encode(theta, "complex", CodecConfig()))[0], ident=k) for k in range(64)]
    raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    t0, sent = time.monotonic(), 0
    while not stop.is_set():
        due = int((time.monotonic() - t0) * rate)
        while sent < due:
            try:
                raw.sendto(frames[sent % 64], ("127.0.0.1", 0))
            except OSError:
                pass
            sent += 1
        time.sleep(0.005)
    counter[0] = sent
    raw.close()


def one(rate: float, periods: int, scale: float, out: Path) -> dict:
    plant_port, ctrl_port, link_port = free_ports(3)
    T = 2 * np.pi
    cmd = [sys.executable, "-m", "cosim", "hil", "--set", "plant.model=exact", f"sim.periods={periods}",
           "--time-scale", str(scale), "--deadline", str(T / scale), "--plant-port", str(plant_port),
           "--controller-port", str(ctrl_port), "--link-port", str(link_port), "--out", str(out), "--no-rerun",
           "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    until = time.monotonic() + 60
    while True:                                  # pids.json may exist empty for a moment
        try:
            pid = json.loads((out / "pids.json").read_text())["plant"]
            break
        except (FileNotFoundError, json.JSONDecodeError):
            if time.monotonic() > until:
                raise
            time.sleep(0.05)
    args = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
    peer = int(args[args.index(b"--peer") + 1].decode().rsplit(":", 1)[1])
    stop, counter = threading.Event(), [0]
    th = threading.Thread(target=spoof, args=(stop, peer, plant_port, rate, counter), daemon=True)
    if rate > 0:
        th.start()
    proc.communicate(timeout=periods * T / scale + 120)
    stop.set()
    if rate > 0:
        th.join(5)
    s = json.loads((out / "summary.json").read_text())
    h = s["hil"]
    return {"rate": rate, "sent": counter[0], "verdict": s["verdict"], "periods": h["periods"],
            "missed": h["deadline_misses"], "forged": h["frames"].get("forged"), "lost": h["frames"].get("lost"),
            "message": s.get("message", "")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[0, 2000, 5000, 10000, 20000])
    ap.add_argument("--periods", type=int, default=300)
    ap.add_argument("--time-scale", type=float, default=50.0)
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("tools/flood.py: a spoofed source address needs a raw socket: run as root", file=sys.stderr)
        return 2
    print(f"signed cosim hil, {args.periods} periods at time scale {args.time_scale:g} "
          f"({2 * np.pi / args.time_scale * 1e3:.0f} ms per period); spoofed forged frames to the plant")
    with tempfile.TemporaryDirectory() as tmp:
        for i, rate in enumerate(args.rates):
            r = one(rate, args.periods, args.time_scale, Path(tmp) / f"r{i}")
            print(f"  {rate:8.0f}/s (sent {r['sent']:7d}): verdict {r['verdict']}, missed {r['missed']} of "
                  f"{r['periods']} periods ({r['missed'] / max(r['periods'], 1):.1%}), forged counted {r['forged']}"
                  + (f"\n            {r['message']}" if r["verdict"] != "ok" else ""),
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
