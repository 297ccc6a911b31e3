"""Kernel-shaped link: the two nodes in their own network namespaces, joined by a veth pair shaped by netem.

    netns cosimP<pid>  10.231.0.1/24  veth vp<pid>  ◄───────────────  veth vc<pid>  10.231.0.2/24  netns cosimC<pid>
       plant node                                   netem on vc egress:               controller node
                                                    rate, delay, loss

Only the addresses inside these two namespaces are used. Where the kernel lacks sch_netem the shaper falls
back to tbf (rate only; delay and loss are then 0 and checked as such). Skipped unless running as root with ``ip`` and
``tc`` available and namespace creation works (CI containers usually lack CAP_SYS_ADMIN). Static
neighbour entries keep ARP out of the lossy path. netem works in wall-clock time: its rate and delay are
real seconds, not scaled by the HIL time scale.
"""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from cosim.config import resolve
from cosim.hil.orchestrator import assemble, hil_settings
from tests.keys import write_key

PY = sys.executable
TAG = f"{os.getpid() % 100000}"
NS_P, NS_C = f"cosimP{TAG}", f"cosimC{TAG}"
DEV_P, DEV_C = f"vp{TAG}", f"vc{TAG}"
IP_P, IP_C = "10.231.0.1", "10.231.0.2"
MAC_P, MAC_C = "02:00:0a:e7:00:01", "02:00:0a:e7:00:02"
RATE_BPS, DELAY_S, LOSS = 4_000_000, 0.005, 0.10


def sh(*cmd, check=True):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=20, check=check)


def _can_netns() -> str | None:
    if os.geteuid() != 0:
        return "needs root"
    if not (shutil.which("ip") and shutil.which("tc")):
        return "needs iproute2 (ip, tc)"
    probe = f"cosimprobe{TAG}"
    r = sh("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


_why = _can_netns()
pytestmark = pytest.mark.skipif(_why is not None, reason=_why or "")


@pytest.fixture
def namespaces():
    try:
        sh("ip", "netns", "add", NS_P)
        sh("ip", "netns", "add", NS_C)
        sh("ip", "link", "add", DEV_P, "address", MAC_P, "type", "veth", "peer", "name", DEV_C, "address", MAC_C)
        sh("ip", "link", "set", DEV_P, "netns", NS_P)
        sh("ip", "link", "set", DEV_C, "netns", NS_C)
        for ns, dev, ip, peer_ip, peer_mac in ((NS_P, DEV_P, IP_P, IP_C, MAC_C), (NS_C, DEV_C, IP_C, IP_P, MAC_P)):
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            sh("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", dev, "up")
            sh("ip", "-n", ns, "neigh", "replace", peer_ip, "lladdr", peer_mac, "dev", dev, "nud", "permanent")
        r = sh("ip", "netns", "exec", NS_C, "tc", "qdisc", "add", "dev", DEV_C, "root", "netem",
               "rate", f"{RATE_BPS // 1000}kbit", "delay", f"{DELAY_S * 1e3:g}ms", "loss", f"{LOSS * 100:g}%",
               "limit", "10000", check=False)
        if r.returncode == 0:
            yield {"kind": "netem", "rate_bps": RATE_BPS, "delay_s": DELAY_S, "loss": LOSS}
            return
        # Kernels without sch_netem (e.g. minimal VM kernels): shape the rate with tbf, no delay or loss.
        r2 = sh("ip", "netns", "exec", NS_C, "tc", "qdisc", "add", "dev", DEV_C, "root", "tbf",
                "rate", f"{RATE_BPS // 1000}kbit", "burst", "2kb", "limit", "1000000", check=False)
        if r2.returncode != 0:
            pytest.skip(f"neither tc netem ({r.stderr.strip()}) nor tbf ({r2.stderr.strip()}) is available")
        yield {"kind": "tbf", "rate_bps": RATE_BPS, "delay_s": 0.0, "loss": 0.0, "netem_error": r.stderr.strip()}
    finally:
        sh("ip", "netns", "del", NS_P, check=False)
        sh("ip", "netns", "del", NS_C, check=False)
        sh("ip", "link", "del", DEV_P, check=False)


# Arrival times are the kernel's receive timestamps (SO_TIMESTAMPNS), so a busy machine that is slow
# to run this reader does not distort the measured rate.
RECEIVER = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; named in the socket module from Python 3.12
s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
s.bind((sys.argv[1], int(sys.argv[2])))
print("READY", flush=True)
s.settimeout(5.0)
times = []
try:
    while True:
        _, anc, _, _ = s.recvmsg(65535, 64)
        stamp = next(c for lvl, typ, c in anc if typ == SO_TIMESTAMPNS)
        times.append(int.from_bytes(stamp[:8], sys.byteorder) + int.from_bytes(stamp[8:16], sys.byteorder) * 1e-9)
        s.settimeout(0.5)
except TimeoutError:
    pass
print(json.dumps(times))
"""

SENDER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(int(sys.argv[3])):
    s.sendto(i.to_bytes(4, "big") + bytes(int(sys.argv[4]) - 4), (sys.argv[1], int(sys.argv[2])))
"""


def kill_all(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(5)
        for s in (p.stdin, p.stdout, p.stderr):
            if s:
                s.close()


def test_netem_shaped_link_between_namespaces(namespaces, tmp_path):
    shaping = namespaces
    loss, delay = shaping["loss"], shaping["delay_s"]
    # 1. probe: measured loss and rate of the shaped direction match the netem configuration
    n, payload = 300, 958                      # 958 + 8 UDP + 20 IP + 14 Ethernet = 1000 bytes per packet
    procs = []
    try:
        rx = subprocess.Popen(["ip", "netns", "exec", NS_P, PY, "-c", RECEIVER, IP_P, "47000"],
                              stdout=subprocess.PIPE, text=True)
        procs.append(rx)
        assert rx.stdout.readline().strip() == "READY"
        sh("ip", "netns", "exec", NS_C, PY, "-c", SENDER, IP_P, "47000", str(n), str(payload))
        out, _ = rx.communicate(timeout=15)
    finally:
        kill_all(procs)
    times = json.loads(out.splitlines()[-1])
    got = len(times)
    sigma = np.sqrt(n * loss * (1 - loss))
    assert abs((n - got) - n * loss) < 4.5 * sigma + 0.5, (shaping, n, got)
    rate = (got - 1) * 1000 * 8 / (times[-1] - times[0])
    assert abs(rate / RATE_BPS - 1) < 0.15, (shaping, rate)

    # 2. the closed loop, nodes in their namespaces, control frames over the shaped direction
    periods, scale = 40, 100.0
    write_key(tmp_path / "key")          # signed, as nodes started by hand must be
    cfg = resolve(overrides={"plant.model": "exact", "sim.periods": periods,
                             "channel.signing_key_file": str(tmp_path / "key")})
    (tmp_path / "config.json").write_text(json.dumps(cfg.values))
    opts = ["-m", "cosim", "node"]
    common = ["--config-json", str(tmp_path / "config.json"), "--time-scale", str(scale), "--exit-with-parent"]
    procs = []
    try:
        ctrl = subprocess.Popen(["ip", "netns", "exec", NS_C, PY, *opts, "controller", *common,
                                 "--listen", f"{IP_C}:47002", "--allow-remote", "--control-to", f"{IP_P}:47001",
                                 "--records", str(tmp_path / "controller.jsonl")],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(ctrl)
        plant = subprocess.Popen(["ip", "netns", "exec", NS_P, PY, *opts, "plant", *common,
                                  "--listen", f"{IP_P}:47001", "--allow-remote", "--state-to", f"{IP_C}:47002", "--wait-go",
                                  "--deadline", str(2 * np.pi / scale), "--records", str(tmp_path / "plant.jsonl")],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(plant)
        assert ctrl.stdout.readline().startswith("READY controller")
        assert plant.stdout.readline().startswith("READY plant")
        plant.stdin.write("go\n")
        plant.stdin.flush()
        assert plant.wait(periods * 2 * np.pi / scale * 3 + 20) == 0
        ctrl.wait(10)
    finally:
        kill_all(procs)
    res = assemble(cfg, tmp_path, scale, hil_settings(cfg, {"hil.time_scale": scale}))
    h = res.extra["hil"]
    assert res.verdict == "ok" and res.periods == periods
    sent, lost = h["frames"]["sent"], h["frames"]["lost"]
    assert sent >= periods and abs(lost - sent * loss) < 4.5 * np.sqrt(sent * loss * (1 - loss)) + 1, h["frames"]
    # every frame crosses the shaper: at least its delay
    assert h["control_wire_s"]["min"] >= 0.9 * delay, h["control_wire_s"]
    assert h["deadline_misses"] >= (1 if lost else 0)
