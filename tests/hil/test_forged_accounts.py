"""Forged datagrams from the peer's own address (a raw socket, as root on the host could send them) are not
the controller's frames: a signed HIL run they hit stays `ok` with its accounts balanced, the forgeries are
counted and named as what they are, and real losses stay losses (cosim/hil/orchestrator.py ``_frame_accounts``)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from channel.capture import ip_udp
from channel.codec import CodecConfig, encode
from channel.framing import FrameCodec
from tests.hil.test_hostile import free_ports
from tests.keys import write_key

PY = sys.executable
T = 2 * np.pi


def wait_pids(out, timeout: float = 60.0) -> dict:
    """The nodes' pids from ``out/pids.json`` once it is written whole (it may exist empty for a moment)."""
    until = time.monotonic() + timeout
    while True:
        try:
            return json.loads((out / "pids.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            if time.monotonic() > until:
                raise
            time.sleep(0.05)


def peer_of(pid: int) -> int:
    """The --peer port the orchestrator gave the plant node (its command line)."""
    args = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
    return int(args[args.index(b"--peer") + 1].decode().rsplit(":", 1)[1])


@pytest.mark.skipif(os.geteuid() != 0, reason="forging the peer's source address needs a raw socket: run as root "
                                              "(the rest of the accounting is tested without it)")
def test_forgeries_from_the_peers_address_are_named_and_do_not_cancel_losses(tmp_path):
    n, scale, forged = 16, 8.0, 30
    write_key(tmp_path / "key")
    plant_port, ctrl_port, link_port = free_ports(3)
    out = tmp_path / "hil"
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", f"sim.periods={n}", "channel.loss=0.2",
           f"channel.signing_key_file={tmp_path / 'key'}", "--time-scale", str(scale), "--deadline", str(T / scale),
           "--plant-port", str(plant_port), "--controller-port", str(ctrl_port), "--link-port", str(link_port),
           "--out", str(out), "--no-rerun", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        peer = peer_of(wait_pids(out)["plant"])
        wrong = FrameCodec(1, 1, signing_key=os.urandom(32))         # the controller's ids, not its key
        theta = np.zeros(101, dtype=complex)
        theta[50], theta[55], theta[45] = 1.0, 0.5 + 0.5j, 0.5 - 0.5j
        raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        time.sleep(1.0)                                              # into the run
        for i in range(forged):
            frame = wrong.control_frames(i % n, encode(theta, "complex", CodecConfig()))[0]
            raw.sendto(ip_udp(("127.0.0.1", peer), ("127.0.0.1", plant_port), frame, ident=i), ("127.0.0.1", 0))
            time.sleep(0.02)
        raw.close()
        stdout, stderr = proc.communicate(timeout=n * T / scale + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    f, h = s["hil"]["frames"], s["hil"]
    assert s["verdict"] == "ok", s["message"]
    assert f["forged"] == forged and f["rejected_by"] == {"bad_signature(signature)": forged}, f
    assert f["balanced"] and f["lost"] == f["lost_on_link"] + f["in_flight"] + f["dropped_by_forwarder"] > 0, f
    assert f"{forged} datagrams that reached the plant from the peer's address failed authentication" in h["notes"][0]
    assert "forged" in s["message"]


def test_a_plant_stall_longer_than_a_period_is_named(tmp_path):
    """The plant node stopped for 1.6 s (SIGSTOP, SIGCONT) in a run whose period is 0.79 s of wall time: the
    verdict's message says the node stalled, and for how long."""
    import signal
    n, scale = 10, 8.0
    out = tmp_path / "hil"
    cmd = [PY, "-m", "cosim", "hil", "--set", "plant.model=exact", f"sim.periods={n}", "--time-scale", str(scale),
           "--deadline", str(T / scale), "--out", str(out), "--no-rerun", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        plant = wait_pids(out)["plant"]
        time.sleep(3.0)
        os.kill(plant, signal.SIGSTOP)
        time.sleep(1.6)
        os.kill(plant, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=n * T / scale + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
    s = json.loads((out / "summary.json").read_text())
    assert any(note.startswith("the plant node stalled") for note in s["hil"]["notes"]), s["hil"]["notes"]
    assert "the plant node stalled" in s["message"]
