"""Link captures (channel/capture.py) read by tools nobody on this team wrote: pymavlink's mavutil and
mavlogdump.py on the .tlog, python-pcapng and tshark (with mavgen's Lua dissector) on the .pcapng.

One run serves every test: signed, rate-limited, lossy, with duplicates and corruption, dense L2 (two
fragments per θ) — so the captures hold lost, late, rejected, duplicated and fragmented datagrams.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from channel.capture import IP_UDP_BYTES, ip_udp, read_pcapng
from channel.framing import FrameCodec
from tests.keys import write_key

ROOT = Path(__file__).resolve().parents[2]
TSHARK_HELP = ("tshark is not installed: the Wireshark dissector test is skipped. Install it with "
               "`sudo apt-get install tshark` (Debian/Ubuntu; .ci/run does) and run the tests again")


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    from cosim.cli import main
    tmp = tmp_path_factory.mktemp("capture")
    key = tmp / "key"
    write_key(key, hex_text=True)
    out, cap = tmp / "run", tmp / "cap"
    sets = ["plant.model=exact", "sim.periods=40", "control.method=l2", "channel.enabled=true",
            "channel.rate_bps=20000", "channel.loss=0.15", "channel.duplicate=0.1", "channel.corrupt=0.15",
            "channel.deadline_s=0.25", "channel.state_loss=0.1", f"channel.signing_key_file={key}"]
    assert main(["run", "paper", "--set", *sets, "--no-rerun", "--quiet", "--out", str(out),
                 "--capture", str(cap)]) == 0
    return json.loads((out / "summary.json").read_text()), cap, bytes.fromhex(key.read_text())


def offline_parser(key):
    """Our own parse with the run's key, for frames read back from a file: every signing timestamp is fresh
    (the replay check belongs to the live receive path, not to reading a log)."""
    return FrameCodec(0, 0, signing_key=key, clock=lambda: 2**47, replay_window=2**48)


def read_tlog(path, key=None):
    """The messages of a .tlog through pymavlink's own file reader (``key``: verify the signatures with it)."""
    from pymavlink import mavutil

    from channel.framing import install_mavutil_dialect
    dialect = install_mavutil_dialect()
    conn = mavutil.mavlink_connection(str(path), dialect=dialect)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=False, initial_timestamp=0)   # simulated signing clock from 1
    out = []
    while (msg := conn.recv_msg()) is not None:
        out.append(msg)
    return out


def test_the_capture_counts_what_the_accounting_counts(captured):
    summary, cap, _ = captured
    files = summary["capture"]["files"]
    link, state_link = summary["channel"]["link"], summary["channel"]["state"]["link"]
    assert files["control_sent"]["datagrams"] == link["sent"]
    assert 8 * files["control_sent"]["wire_bytes"] == link["bits_on_wire"]
    assert files["state_sent"]["datagrams"] == state_link["sent"]
    assert 8 * files["state_sent"]["wire_bytes"] == state_link["bits_on_wire"]
    # and the files themselves hold those bytes: every packet a 28-byte IPv4/UDP header on its frame
    for name, c in files.items():
        packets = read_pcapng(cap / f"{name}.pcapng")
        assert len(packets) == c["datagrams"]
        assert sum(len(p) for _, p, _ in packets) == c["wire_bytes"] == c["frame_bytes"] + IP_UDP_BYTES * len(packets)
        tlog = (cap / f"{name}.tlog").read_bytes()
        assert len(tlog) == c["frame_bytes"] + 8 * c["datagrams"]
    # received copies: what the link delivered, duplicates included
    assert files["control_received"]["datagrams"] == link["delivered"] + link["duplicated"]


def test_lost_and_late_datagrams_are_marked_where_they_were_sent(captured):
    summary, cap, _ = captured
    frames = summary["channel"]["frames"]
    comments = [c for _, _, c in read_pcapng(cap / "control_sent.pcapng")]
    assert sum(bool(c) and c.startswith("lost") for c in comments) == frames["lost"] > 0
    assert sum(c == "late" for c in comments) == frames["late"]
    assert sum(bool(c) and c.startswith("rejected") for c in comments) == frames["rejected"]
    assert sum(c is None for c in comments) == frames["delivered"]
    received = [c for _, _, c in read_pcapng(cap / "control_received.pcapng")]
    assert all(c for c in received)                      # every arrival carries the receive path's outcome
    assert any("corrupted on the link" in c and c.startswith("rejected") for c in received)
    assert any("a duplicate copy" in c for c in received)


def test_every_frame_of_the_tlog_parses_with_pymavlink_and_matches_our_parse(captured):
    _, cap, key = captured
    ours = offline_parser(key)
    blob = (cap / "control_sent.tlog").read_bytes()
    frames = []
    i = 0
    while i < len(blob):                                 # 8-byte big-endian µs, then the MAVLink 2 frame
        n = 12 + blob[i + 9] + (13 if blob[i + 10] & 1 else 0)   # header 10 + payload + CRC 2 + signature
        frames.append((int.from_bytes(blob[i:i + 8], "big"), blob[i + 8:i + 8 + n]))
        i += 8 + n
    msgs = read_tlog(cap / "control_sent.tlog", key)
    assert len(msgs) == len(frames) > 0
    fragmented = 0
    for (us, frame), msg in zip(frames, msgs):
        mine = ours.parse(frame)
        assert mine.signed and msg.get_signed()            # both verified the signature with the run's key
        assert msg.get_type() == mine.message == "SPARSE_CONTROL"
        assert (msg.k, msg.frag_index, msg.frag_count) == (mine.k, mine.fragment.frag_index, mine.fragment.frag_count)
        assert msg._timestamp == pytest.approx(us / 1e6, abs=1e-6)
        fragmented += mine.fragment.frag_count > 1
    assert fragmented > 0
    for msg in read_tlog(cap / "state_sent.tlog"):
        assert msg.get_type() == "PLANT_STATE" and msg.n_states == 2


def test_mavlogdump_lists_every_frame(captured):
    """pymavlink's mavlogdump.py itself, with the dialect installed where pymavlink looks (``make`` does it)."""
    from channel.dialect.tools import install
    install()
    _, cap, _ = captured
    script = Path(sys.executable).parent / "mavlogdump.py"
    for name, types in (("control_sent", "SPARSE_CONTROL"), ("state_received", "PLANT_STATE")):
        out = subprocess.run([sys.executable, str(script), "--dialect", "cosim_ncs", "--types",
                              "SPARSE_CONTROL,PLANT_STATE", str(cap / f"{name}.tlog")],
                             capture_output=True, text=True, check=True).stdout.splitlines()
        n = len(read_tlog(cap / f"{name}.tlog"))
        assert len(out) == n > 0
        assert all(f": {types} {{k : " in line for line in out)


def test_ip_udp_headers_are_valid_internet_packets():
    pkt = ip_udp(("127.0.0.1", 14551), ("127.0.0.1", 14550), b"\xfd" + bytes(30), ident=7)
    assert len(pkt) == IP_UDP_BYTES + 31
    from channel.capture import _checksum
    assert _checksum(pkt[:20]) == 0                      # the IPv4 header checksum verifies
    pseudo = pkt[12:20] + bytes([0, 17]) + pkt[24:26]
    assert _checksum(pseudo + pkt[20:]) == 0              # and the UDP checksum over the pseudo-header


def tshark_fields(capture, lua, fields):
    cmd = ["tshark", "-X", f"lua_script:{lua}", "-r", str(capture), "-o", "ip.check_checksum:TRUE",
           "-o", "udp.check_checksum:TRUE", "-T", "fields", "-E", "separator=;"]
    for f in fields:
        cmd += ["-e", f]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return [line.split(";") for line in res.stdout.splitlines()]


def test_tshark_decodes_every_frame_with_the_generated_dissector(captured, tmp_path):
    if shutil.which("tshark") is None:
        if os.environ.get("COSIM_REQUIRE_TSHARK"):
            pytest.fail("COSIM_REQUIRE_TSHARK is set (.ci/run) but tshark is missing: " + TSHARK_HELP)
        pytest.skip(TSHARK_HELP)
    from channel.dialect.tools import generate
    lua = generate("wireshark", tmp_path / "cosim_ncs.lua")
    _, cap, key = captured
    ours = offline_parser(key)
    p = "mavlink_proto."
    sc = [p + "SPARSE_CONTROL_" + f for f in ("k", "n_coeffs", "basis", "index_coding", "value_coding", "value_bits",
                                              "n_support", "scale", "data_bits", "frag_index", "frag_count")]
    rows = tshark_fields(cap / "control_sent.pcapng", lua, ["ip.checksum.status", "udp.checksum.status",
                                                           p + "msgid", *sc, p + "length", "frame.comment"])
    packets = read_pcapng(cap / "control_sent.pcapng")
    assert len(rows) == len(packets) > 0
    from channel.codec import BASES, INDEX_CODINGS, VALUE_CODINGS
    for row, (_, pkt, comment) in zip(rows, packets):
        mine = ours.parse(pkt[IP_UDP_BYTES:])
        fr = mine.fragment
        assert row[:2] == ["1", "1"]                      # 1 = good: tshark verified both checksums (0 bad, 2 unverified)
        assert int(row[2]) == 42100
        f = row[3:3 + len(sc)]
        assert [int(v) for v in f[:2]] == [mine.k, fr.n_coeffs]
        assert (BASES[int(f[2])], INDEX_CODINGS[int(f[3])], VALUE_CODINGS[int(f[4])]) == \
            (fr.basis, fr.index_coding, fr.value_coding)
        assert [int(f[5]), int(f[6])] == [fr.value_bits, fr.n_support] and float(f[7]) == fr.scale
        assert [int(v) for v in f[8:]] == [fr.data_bits, fr.frag_index, fr.frag_count]
        assert int(row[-2]) == pkt[IP_UDP_BYTES + 1]
        assert (row[-1] or None) == comment
    states = tshark_fields(cap / "state_received.pcapng", lua,
                           [p + "msgid", p + "PLANT_STATE_k", p + "PLANT_STATE_n_states", p + "PLANT_STATE_plan_first"]
                           + [p + f"PLANT_STATE_x_{i}" for i in range(16)])
    got = [m for m in read_tlog(cap / "state_received.tlog")]
    assert len(states) == len(got) > 0
    for row, msg in zip(states, got):
        assert int(row[0]) == 42101 and int(row[1]) == msg.k and int(row[2]) == msg.n_states
        assert int(row[3] or 0) == msg.plan_first
        # tshark prints a double with 15 significant digits (DBL_DIG): equal to half a unit in the 15th digit
        np.testing.assert_allclose([float(v) for v in row[4:]], msg.x, rtol=1e-14, atol=0)
