"""Every bit of a frame labelled (channel/layout.py ``bit_layout``, ``cosim frame --explain``): the spans
tile the frame, the index code and the values take exactly the packet's data_bits across its fragments,
and each value span names the coefficient that decode puts there."""
from __future__ import annotations

import numpy as np
import pytest

from channel.codec import CodecConfig, decode, encode
from channel.framing import CHUNK_BYTES, PLAN_CHUNK_BYTES, FrameCodec
from channel.layout import PARTS, bit_layout, packet_bits


def theta_of(kind, n_coeffs, support, seed=0):
    rng = np.random.default_rng(seed)
    if kind == "real":
        t = np.zeros(n_coeffs)
        t[support] = rng.normal(size=len(support))
        return t
    m = n_coeffs // 2
    t = np.zeros(n_coeffs, dtype=complex)
    for j in support:
        v = complex(rng.normal(), rng.normal() if j else 0.0)
        t[m + j], t[m - j] = v, np.conj(v)
    return t


CASES = [("real", "fixed", "float32", 12, [2, 9, 40], None),
         ("complex", "enumerative", "float32", 32, [5, 10], None),
         ("complex", "bitmap", "uniform", 5, [0, 3, 7, 20], bytes(range(32))),
         ("real", "bitmap", "float16", 16, [1, 50, 100], None),
         ("real", "auto", "float32", 32, list(range(101)), None),          # dense: two fragments
         ("complex", "fixed", "float32", 32, list(range(51)), bytes(range(32)))]


@pytest.mark.parametrize("kind,index,value,bits,support,key", CASES)
def test_the_spans_tile_every_frame_and_the_data_is_the_packets(kind, index, value, bits, support, key):
    theta = theta_of(kind, 101, support)
    packet = encode(theta, kind, CodecConfig(index_coding=index, value_coding=value, value_bits=bits))
    frames = FrameCodec(1, 1, signing_key=key).control_frames(7, packet)
    data = 0
    for i, frame in enumerate(frames):
        spans = bit_layout(frame, packet, i, CHUNK_BYTES)
        assert spans[0].start == 0 and all(a.start + a.bits == b.start for a, b in zip(spans, spans[1:]))
        assert spans[-1].start + spans[-1].bits == 8 * len(frame)
        assert {s.part for s in spans} <= set(PARTS)
        assert any(s.part == "signature" for s in spans) == (key is not None)
        data += sum(s.bits for s in spans if s.part in ("index", "value")) + sum(s.missing for s in spans)
    assert data == packet.data_bits
    assert len(frames) == -(-(-(-packet.data_bits // 8)) // CHUNK_BYTES)     # the dense cases fragment
    # each value span says which coefficient it is and what decode makes of it
    decoded = decode(packet)
    m = 101 // 2
    for s in packet_bits(packet):
        if s.part != "value":
            continue
        what, j = s.name.split(" j=")
        j = int(j)
        v = decoded[j] if kind == "real" else (decoded[m + j].real if what == "Re θ" else decoded[m + j].imag)
        assert s.value.startswith(f"{v:.6g} ({value}")


def test_a_plan_is_labelled_per_period():
    rows = np.stack([theta_of("real", 21, [1, 4]), theta_of("real", 21, [0, 4, 9], seed=1)])
    packet = encode(rows, "real", CodecConfig(index_coding="fixed"))
    frame = FrameCodec(1, 1).control_frames(3, packet)[0]
    names = [s.name for s in bit_layout(frame, packet, 0, PLAN_CHUNK_BYTES) if s.part == "value"]
    assert names == ["θ h=0 j=1", "θ h=0 j=4", "θ h=1 j=0", "θ h=1 j=4", "θ h=1 j=9"]


@pytest.mark.parametrize("suffix", [".svg", ".png"])
def test_cosim_frame_explain_prints_and_draws_the_bits(tmp_path, capsys, suffix):
    from cosim.cli import main
    out = tmp_path / f"frame{suffix}"
    assert main(["frame", "--explain", "--figure", str(out)]) == 0
    text = capsys.readouterr().out
    head = text.splitlines()[0]                      # "θ[50] (...): ..., payload P bits; ..."
    payload = int(head.split("payload ")[1].split(" bits")[0])
    summary = [line for line in text.splitlines() if "bits in" in line and "header 80" in line]
    assert len(summary) == 1
    parts = dict(p.strip().rsplit(" ", 1) for p in summary[0].split(": ", 1)[1].split(" (+")[0].split(","))
    assert int(parts["index"]) + int(parts["value"]) + int(parts.get("truncated", "0 off").split()[0]) == payload
    assert out.stat().st_size > 1000
