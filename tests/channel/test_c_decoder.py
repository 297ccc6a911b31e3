"""An embedded peer decodes our captures: mavgen's C headers for the dialect are generated here, the C program
tests/c/decode_frames.c is compiled with the system compiler, and what it prints of every frame of a run's
.tlog — header fields, signatures verified with the run's key, fragments reassembled, θ̂[k] decoded from the
bit layout of channel/codec.py's docstring — must equal the project's own parse and decode.

The runs cover unsigned and signed frames, fragmented packets (dense L2 in two fragments), every value coding
(float32, float16, uniform b = 5) and every index coding (fixed, bitmap, enumerative), both bases, a plan
(headers only) and a link that corrupts frames (the C parser's bad CRCs = our rejections).
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from channel.codec import decode
from channel.framing import FrameCodec, FrameError
from channel.receive import Reassembler
from tests.keys import write_key

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "tests" / "c" / "decode_frames.c"

RUNS = {
    "complex-enumerative-float32-signed": ["channel.index_coding=enumerative", "channel.value_coding=float32"],
    "real-fixed-float16": ["basis.kind=real", "channel.index_coding=fixed", "channel.value_coding=float16"],
    "uniform5-bitmap-dense-fragments-signed": ["control.method=l2", "channel.index_coding=bitmap",
                                               "channel.value_coding=uniform", "channel.value_bits=5"],
    "real-l2-float32-fragments": ["basis.kind=real", "control.method=l2", "channel.index_coding=fixed"],
    "plan-h2-signed": ["control.horizon=2", "control.iterations=30"],
    "corrupting-link": ["channel.corrupt=0.3"],
}


@pytest.fixture(scope="module")
def decoder(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc or gcc) on this machine: the C decoder test needs one")
    from channel.dialect.tools import generate
    tmp = tmp_path_factory.mktemp("c")
    headers = generate("c", tmp / "mavlink")
    exe = tmp / "decode_frames"
    subprocess.run([cc, "-O1", "-std=c11", "-Wall", "-Werror", "-Wno-address-of-packed-member", "-I", str(headers),
                    "-o", str(exe), str(SOURCE)], check=True, capture_output=True, text=True)
    return exe


def captured_run(tmp: Path, name: str, sets: list[str]):
    from cosim.cli import main
    key = None
    extra = []
    if name.endswith("signed"):
        key = write_key(tmp / "key", hex_text=True)
        extra = [f"channel.signing_key_file={tmp / 'key'}"]
    assert main(["run", "paper", "--set", "plant.model=exact", "sim.periods=12", *sets, *extra, "--no-rerun",
                 "--quiet", "--out", str(tmp / "run"), "--capture", str(tmp / "cap")]) == 0
    return tmp / "cap", key


def tlog_frames(path: Path):
    blob, i, out = path.read_bytes(), 0, []
    while i < len(blob):
        n = 12 + blob[i + 9] + (13 if blob[i + 10] & 1 else 0)
        out.append((int.from_bytes(blob[i:i + 8], "big"), blob[i + 8:i + 8 + n]))
        i += 8 + n
    return out


def ours(frames, key):
    """What the C program should print, from the project's parse, reassembly and decode."""
    codec = FrameCodec(0, 0, signing_key=key, clock=lambda: 2**47, replay_window=2**48)
    lines, ra = [], Reassembler()
    for us, frame in frames:
        try:
            f = codec.parse(frame)
        except FrameError as err:
            lines.append(("BAD", us, err.reason.value))
            continue
        if f.message == "PLANT_STATE":
            lines.append(("STATE", us, f.k, len(f.x), f.x))
            continue
        fr = f.fragment
        lines.append(("FRAME", us, f.message, int(f.signed), f.k, fr.n_coeffs, fr.basis, fr.index_coding,
                      fr.value_coding, fr.value_bits, fr.n_support, fr.scale, fr.data_bits, fr.frag_index,
                      fr.frag_count, fr.horizon))
        if ra.k != f.k:
            ra.reset(f.k)
        _, done = ra.add(f)
        for packet, _ in done:
            lines.append(("THETA", f.k, packet.horizon, decode(packet)))
    return lines


def c_lines(exe, tlog, key):
    args = [str(exe), str(tlog)] + ([key.hex()] if key else [])
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout.splitlines()


def kv(words):
    return dict(w.split("=", 1) for w in words)


ENUM = {"basis": ("real", "complex"), "index_coding": ("fixed", "bitmap", "enumerative"),
        "value_coding": ("float32", "float16", "uniform")}


@pytest.mark.parametrize("name", list(RUNS))
def test_the_c_decoder_agrees_with_ours_field_for_field(decoder, tmp_path, name):
    cap, key = captured_run(tmp_path, name, RUNS[name])
    side = "received" if name == "corrupting-link" else "sent"
    checked = {"frames": 0, "theta": 0, "bad": 0}
    for direction in ("control", "state"):
        tlog = cap / f"{direction}_{side}.tlog"
        want, got = ours(tlog_frames(tlog), key), c_lines(decoder, tlog, key)
        assert len(got) == len(want) > 0
        for w, g in zip(want, got):
            words = g.split()
            if w[0] == "BAD":
                assert words[:3] == ["BAD", str(w[1]), "crc"], (w, g)
                checked["bad"] += 1
            elif w[0] == "STATE":
                assert words[:3] == ["FRAME", str(w[1]), "PLANT_STATE"]
                f = kv(words[3:])
                assert (int(f["k"]), int(f["n_states"])) == (w[2], w[3])
                np.testing.assert_array_equal([float(v) for v in f["x"].split(",")], w[4])
            elif w[0] == "FRAME":
                assert words[:3] == ["FRAME", str(w[1]), w[2]]
                f = kv(words[3:])
                assert int(f["signed"]) == w[3] == int(key is not None)
                assert [int(f[k]) for k in ("k", "n_coeffs")] == list(w[4:6])
                assert [ENUM[k][int(f[k])] for k in ("basis", "index_coding", "value_coding")] == list(w[6:9])
                assert [int(f["value_bits"]), int(f["n_support"])] == list(w[9:11])
                assert np.float32(float(f["scale"])) == np.float32(w[11])
                assert int(f["data_bits"]) == w[12] and f["frag"] == f"{w[13]}/{w[14]}"
                assert int(f["horizon"]) == w[15]
                checked["frames"] += 1
            else:
                _, k, horizon, theta = w
                if horizon > 1:
                    assert g == f"UNDECODED k={k} plans are printed as headers only"
                    continue
                assert words[:2] == ["THETA", f"k={k}"], (w, g)
                real = not np.iscomplexobj(theta)
                m = 0 if real else len(theta) // 2
                c_theta = np.zeros_like(theta)
                for item in words[2:]:
                    j, v = item.split("=")
                    parts = [float(p) for p in v.split(":")]
                    c_theta[int(j) + m] = parts[0] if real else complex(parts[0], parts[1])
                    if not real and int(j):
                        c_theta[m - int(j)] = complex(parts[0], -parts[1])
                np.testing.assert_array_equal(c_theta, theta)            # bit for bit
                checked["theta"] += 1
    assert checked["frames"] > 0
    if name != "plan-h2-signed":
        assert checked["theta"] > 0
    if name == "corrupting-link":
        assert checked["bad"] > 0
