"""`cosim hil --capture`: each node captures its own two sides on the wall clock, the senders' files get the
fates the receivers' show, and an attacker's datagrams are in the receiver's capture with the receive path's
verdict (channel/capture.py, cosim/hil/nodes.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from channel.capture import IP_UDP_BYTES, read_pcapng
from channel.framing import FrameCodec
from tests.hil.test_hostile import attack_stats, attacker, free_ports
from tests.keys import write_key

PY = sys.executable
T = 2 * np.pi


def test_an_attacked_lossy_hil_run_is_captured_on_both_nodes(tmp_path):
    n, scale = 12, 8.0
    key = tmp_path / "key"
    write_key(key)
    plant_port, ctrl_port, link_port = free_ports(3)
    out, cap = tmp_path / "hil", tmp_path / "cap"
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", f"sim.periods={n}", "channel.loss=0.25",
           f"channel.signing_key_file={key}", "--time-scale", str(scale), "--deadline", str(T / scale),
           "--plant-port", str(plant_port), "--controller-port", str(ctrl_port), "--link-port", str(link_port),
           "--out", str(out), "--capture", str(cap), "--no-rerun", "--quiet"]
    run_s = n * T / scale
    atk = attacker([plant_port, ctrl_port], duration=run_s + 2, rate=100, seed=3, period_wall=T / scale)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=run_s + 60)
        attack_stats(atk)
    finally:
        if atk.poll() is None:
            atk.kill()
    assert r.returncode == 0, r.stdout + r.stderr
    h = json.loads((out / "summary.json").read_text())["hil"]
    files = {p.stem: read_pcapng(p) for p in cap.glob("*.pcapng")}
    assert set(files) == {"control_sent", "control_received", "state_sent", "state_received"}
    # the senders' files hold what the nodes sent: the controller's fragments, the plant's n states
    assert len(files["state_sent"]) == n
    sent_frames = files["control_sent"]
    assert len(sent_frames) == h["frames"]["sent"] > 0
    # every frame is ours, signed, and times are wall-clock µs of this run
    codec = FrameCodec(0, 0, signing_key=key.read_bytes(), clock=lambda: 2**47, replay_window=2**48)
    now_us = time.time() * 1e6
    for us, pkt, _ in sent_frames:
        assert codec.parse(pkt[IP_UDP_BYTES:]).signed
        assert now_us - 600e6 < us <= now_us
    # the senders' comments: the forwarder's losses are the control datagrams that never reached the plant
    fates = h["capture"]["control"]
    lost_on_link = h["forwarders"][0]["link"]["lost"]
    assert fates["lost"] >= lost_on_link > 0
    assert sum(fates.values()) == len(sent_frames)
    assert sum(1 for _, _, c in sent_frames if c and c.startswith("lost")) == fates["lost"]
    # the attacker's datagrams reached both nodes, from its own port, each with the receive path's verdict
    for name in ("control_received", "state_received"):
        rows = files[name]
        assert all(c for _, _, c in rows)
        sources = {int.from_bytes(p[20:22], "big") for _, p, _ in rows}
        assert len(sources) >= 2, name                     # the peer and the attacker
        foreign = [c for _, _, c in rows if c.startswith("foreign")]
        assert len(foreign) > 10, (name, [c for _, _, c in rows][:5])


def test_the_mirror_copies_only_what_passed_the_source_check(tmp_path):
    """A garbage flood from another port reaches the plant: the watcher on --mirror gets the run's own
    datagrams, not the flood (before: 7066 mirrored against 60 genuine under a 1000/s flood)."""
    import socket
    import threading
    n, scale = 10, 8.0
    plant_port, ctrl_port, link_port, mirror_port = free_ports(4)
    watcher = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    watcher.bind(("127.0.0.1", mirror_port))
    watcher.settimeout(0.2)
    got, stop = [], threading.Event()

    def listen():
        while not stop.is_set():
            try:
                got.append(watcher.recv(2048))
            except socket.timeout:
                pass
    th = threading.Thread(target=listen, daemon=True)
    th.start()
    out = tmp_path / "hil"
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", f"sim.periods={n}", "--time-scale", str(scale),
           "--deadline", str(T / scale), "--plant-port", str(plant_port), "--controller-port", str(ctrl_port),
           "--link-port", str(link_port), "--mirror", f"127.0.0.1:{mirror_port}", "--out", str(out), "--no-rerun",
           "--quiet"]
    run_s = n * T / scale
    atk = attacker([plant_port], duration=run_s + 2, rate=500, seed=4, period_wall=T / scale)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=run_s + 60)
        sent = sum(attack_stats(atk)["sent"].values())
    finally:
        if atk.poll() is None:
            atk.kill()
        stop.set()
        th.join(2)
        watcher.close()
    assert r.returncode == 0, r.stdout + r.stderr
    h = json.loads((out / "summary.json").read_text())["hil"]
    genuine = n + h["frames"]["delivered"] + h["frames"]["late"] + h["frames"]["duplicate"]
    assert sent > 1000 and h["frames"]["foreign"] > 500
    assert genuine <= len(got) <= genuine + 5, (len(got), genuine)
