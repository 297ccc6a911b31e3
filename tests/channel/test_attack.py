"""Tests of the bounded UDP adversary (channel.attack): real datagrams to a socket bound on 127.0.0.1."""
import json
import math
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from channel import codec
from channel.attack import (
    ALL_KINDS,
    CONTROLLER_ID,
    SENSOR_ID,
    main,
    read_replay_file,
    run_attack,
)
from channel.codec import EncodedPacket
from channel.dialect import cosim_ncs as mav
from channel.framing import HEADER_LEN, FrameCodec, FrameError
from channel.framing import FrameErrorReason as R

LO = "127.0.0.1"
ROOT = Path(__file__).resolve().parents[2]
K0 = 100                                   # k guess, pinned by a huge period_wall_s
KINDS = tuple(k for k in ALL_KINDS if k != "replay")
WELL_FORMED = tuple(k for k in KINDS if k not in ("random", "truncated"))
KEY = bytes(range(32))                     # the "genuine" key the forgeries do not know


@pytest.fixture
def sink():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((LO, 0))
    yield s
    s.close()


def attack(sink, *, count, n_coeffs=101, basis="complex", n_states=2, **kw):
    """Run the attack at ``sink`` while a thread receives; returns (stats, datagrams received)."""
    got, expected = [], []

    def rx():                                   # until all sent datagrams are in (or 2 s)
        sink.settimeout(0.005)
        deadline = time.monotonic() + 2.0
        while not (expected and len(got) >= expected[0]) and time.monotonic() < deadline:
            try:
                got.append(sink.recv(70000))
            except TimeoutError:
                pass

    th = threading.Thread(target=rx, daemon=True)
    th.start()
    kw = dict(duration_s=5.0, rate_hz=0.0, seed=7, period_wall_s=1e6, k0=K0) | kw
    stats = run_attack([sink.getsockname()], n_coeffs=n_coeffs, basis=basis, n_states=n_states, count=count, **kw)
    expected.append(sum(stats.sent.values()))
    th.join(3.0)
    sink.settimeout(0.005)
    with pytest.raises(TimeoutError):           # and nothing more
        sink.recv(70000)
    return stats, got


def parse(data, key=None):
    try:
        return FrameCodec(signing_key=key).parse(data)
    except FrameError as exc:
        return exc


def by_kind(datagrams, kinds):
    out = {k: [] for k in kinds}
    for i, d in enumerate(datagrams):            # one target: datagram i is of kind i mod len(kinds)
        out[kinds[i % len(kinds)]].append(d)
    return out


def raw_x(data):
    """PLANT_STATE x straight from the payload (the parser refuses to hand non-finite values out)."""
    payload = data[HEADER_LEN:HEADER_LEN + data[1]]
    layout = mav.MAVLink_plant_state_message.unpacker
    return layout.unpack(payload.ljust(layout.size, b"\0"))[:16]


def reassemble(frames):
    """Complete packets among SPARSE_CONTROL frames whose fragments come in order, one packet at a time."""
    out, parts = [], []
    for f in frames:
        if f.message != "SPARSE_CONTROL":
            continue
        g = f.fragment
        if g.frag_index != len(parts):
            parts = []
        if g.frag_index == len(parts):
            parts.append(g)
        if parts and len(parts) == g.frag_count:
            out.append(EncodedPacket(g.n_coeffs, g.basis, g.index_coding, g.value_coding, g.value_bits, g.scale,
                                     g.n_support, b"".join(q.chunk for q in parts), g.data_bits))
            parts = []
    return out


def test_sends_exactly_count_datagrams(sink):
    stats, got = attack(sink, count=37)
    assert len(got) == 37 and stats.total == 37 and stats.errors == 0
    assert set(stats.sent) == set(KINDS) and sum(stats.sent.values()) == 37
    assert stats.sent["random"] == 3 and stats.sent["spoofed_ids"] == 2    # round-robin: 37 = 2*14 + 9


@pytest.mark.parametrize("basis, n_coeffs", [("complex", 101), ("real", 300)])
def test_every_kind_is_what_it_claims(sink, basis, n_coeffs):
    n_states, cycles = 2, 6
    stats, got = attack(sink, count=cycles * len(KINDS), n_coeffs=n_coeffs, basis=basis, n_states=n_states)
    assert len(got) == cycles * len(KINDS) and all(v == cycles for v in stats.sent.values())
    dg = by_kind(got, KINDS)

    def frames(kind, message):
        out = [parse(d) for d in dg[kind]]
        assert all(not isinstance(f, FrameError) and f.message == message for f in out), (kind, out)
        return out

    assert all(isinstance(parse(d), FrameError) for d in dg["random"])
    assert [parse(d).reason for d in dg["truncated"]] == [R.LENGTH, R.CRC] * (cycles // 2)

    for kind, lo, hi in (("control_future", K0 + 1, K0 + 5), ("control_past", K0 - 50, K0 - 1),
                         ("control_huge_k", 2**32 - 1, 2**32 - 1), ("control_current", K0 - 1, K0 + 1)):
        fs = frames(kind, "SPARSE_CONTROL")
        assert all(lo <= f.k <= hi and (f.system_id, f.component_id) == CONTROLLER_ID for f in fs), kind
        assert all(f.fragment.n_coeffs == n_coeffs and f.fragment.basis == basis for f in fs), kind
    assert all(f.fragment.frag_index == 0 for f in frames("control_current", "SPARSE_CONTROL"))

    # complete packets of the plausible kinds decode with the real codec to an N-vector
    for kind in ("control_future", "control_past", "control_huge_k", "spoofed_ids"):
        packets = reassemble(parse(d) for d in dg[kind])
        assert packets and all(codec.decode(p).shape == (n_coeffs,) for p in packets), kind

    wrong_n = frames("control_wrong_n", "SPARSE_CONTROL")
    assert all(f.fragment.frag_count == 1 and f.fragment.n_coeffs != n_coeffs for f in wrong_n)
    assert 65535 in {f.fragment.n_coeffs for f in wrong_n}
    assert max(f.fragment.n_support for f in wrong_n) > 1000          # a claimed, not a real, support

    over = [parse(d) for d in dg["control_oversized"]]
    ok = [f for f in over if not isinstance(f, FrameError)]
    assert ok and all(f.fragment.data_bits == 65535 and f.fragment.frag_count == 35 for f in ok)
    assert {(e.reason, e.field) for e in over if isinstance(e, FrameError)} == {
        (R.BAD_FIELD, "frag_count"), (R.BAD_FIELD, "frag_index")}

    for kind, lo, hi in (("state_future", K0 + 1, K0 + 5), ("state_past", K0 - 50, K0 - 1),
                         ("state_huge_k", 2**32 - 1, 2**32 - 1)):
        fs = frames(kind, "PLANT_STATE")
        assert all(lo <= f.k <= hi and len(f.x) == n_states and np.all(np.isfinite(f.x)) for f in fs), kind
        assert all((f.system_id, f.component_id) == SENSOR_ID for f in fs), kind
    assert {len(f.x) for f in frames("state_wrong_n", "PLANT_STATE")} <= {16, n_states + 1, n_states - 1}

    for d in dg["state_nonfinite"]:                   # valid CRC (checked first), then the field check
        e = parse(d)
        assert isinstance(e, FrameError) and (e.reason, e.field) == (R.BAD_FIELD, "x")
        assert not all(map(math.isfinite, raw_x(d)[:n_states]))

    spoofed = [parse(d) for d in dg["spoofed_ids"]]
    assert all(not isinstance(f, FrameError) for f in spoofed)
    assert {((f.system_id, f.component_id), f.message) for f in spoofed} == {
        ((CONTROLLER_ID[0] + 2, 1), "SPARSE_CONTROL"), ((SENSOR_ID[0] + 2, 1), "PLANT_STATE")}


def test_signed_forgeries_fail_verification(sink):
    _, got = attack(sink, count=3 * len(KINDS), signed_forgeries=True)
    dg = by_kind(got, KINDS)
    for kind in WELL_FORMED:
        for d in dg[kind]:
            assert d[2] & mav.MAVLINK_IFLAG_SIGNED, kind
            e = parse(d, key=KEY)
            assert isinstance(e, FrameError) and e.reason is R.BAD_SIGNATURE, (kind, e)
    for d in dg["control_future"]:                   # without a key they pass, as unverified
        f = parse(d)
        assert not isinstance(f, FrameError) and not f.signed
    assert all(not d[2] & mav.MAVLINK_IFLAG_SIGNED for d in dg["truncated"])   # only well-formed kinds are signed


def test_same_seed_same_bytes(sink):
    for signed in (False, True):
        runs = [attack(sink, count=2 * len(KINDS), seed=s, signed_forgeries=signed)[1] for s in (3, 3, 4)]
        assert runs[0] == runs[1] and len(runs[0]) == 2 * len(KINDS)
        assert runs[0] != runs[2]


def test_replay_resends_the_file(sink, tmp_path):
    frames = [FrameCodec(*CONTROLLER_ID).state_frame(k, np.array([1.0, -2.0])) for k in range(3)]
    f = tmp_path / "captured.hex"
    f.write_text("# captured\n" + "\n".join(d.hex() for d in frames) + "\n\n")
    replay = read_replay_file(f)
    assert replay == frames
    stats, got = attack(sink, count=5, kinds=("replay",), replay=replay)
    assert got == frames + frames[:2] and stats.sent == {"replay": 5}
    stats, got = attack(sink, count=4, kinds=("random", "replay"))   # no datagrams: replay is skipped
    assert stats.sent == {"random": 4} and len(got) == 4
    with pytest.raises(ValueError, match="nothing to send"):
        run_attack([(LO, 9)], n_coeffs=101, basis="complex", n_states=2, count=1, duration_s=1, rate_hz=0,
                   seed=0, kinds=("replay",))
    (tmp_path / "bad.hex").write_text("fd00zz\n")
    with pytest.raises(ValueError, match="bad.hex:1"):
        read_replay_file(tmp_path / "bad.hex")


@pytest.mark.parametrize("host", ["10.0.0.1", "8.8.8.8", "0.0.0.0", "::1", "example.com"])
def test_refuses_non_loopback_targets(host, capsys):
    with pytest.raises(ValueError, match="not IPv4 loopback"):
        run_attack([(LO, 9), (host, 9)], n_coeffs=101, basis="complex", n_states=2, count=1, duration_s=1,
                   rate_hz=0, seed=0)
    assert main(["--target", f"{host}:9", "--count", "1"]) == 2
    assert "not IPv4 loopback" in capsys.readouterr().err


def test_localhost_and_other_127_addresses_are_loopback(sink):
    port = sink.getsockname()[1]
    stats = run_attack([("localhost", port), ("127.0.0.2", port)], n_coeffs=101, basis="complex", n_states=2,
                       count=4, duration_s=1, rate_hz=0, seed=0, kinds=("random",))
    assert stats.total == 4


@pytest.mark.parametrize("bad", [dict(kinds=("nope",)), dict(n_coeffs=100), dict(n_states=17),
                                 dict(duration_s=math.inf), dict(rate_hz=-1.0), dict(count=-1)])
def test_invalid_arguments(bad):
    kw = dict(n_coeffs=101, basis="complex", n_states=2, count=1, duration_s=1.0, rate_hz=0.0, seed=0) | bad
    with pytest.raises(ValueError):
        run_attack([(LO, 9)], **kw)


def test_stop_ends_the_attack(sink):
    stop = threading.Event()
    threading.Timer(0.1, stop.set).start()
    t = time.monotonic()
    stats, got = attack(sink, count=10**6, rate_hz=500.0, duration_s=10.0, stop=stop)
    assert time.monotonic() - t < 1.0 and 0 < stats.total < 200 and len(got) == stats.total
    stop.set()
    assert attack(sink, count=10, stop=stop)[0].total == 0                  # already set: nothing sent


def test_duration_and_rate_bound_the_attack(sink):
    t = time.monotonic()
    stats, _ = attack(sink, count=10**6, rate_hz=200.0, duration_s=0.15)
    elapsed = time.monotonic() - t
    assert 0.14 < elapsed < 0.6 and 10 <= stats.total <= 31
    t = time.monotonic()
    assert attack(sink, count=10, rate_hz=100.0)[0].total == 10
    assert time.monotonic() - t >= 0.09                                     # 10 sends at 0, 10, ..., 90 ms


def test_send_errors_are_counted_not_raised():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LO, 0))
    port = s.getsockname()[1]
    s.close()                                                               # nobody listens: ECONNREFUSED
    stats = run_attack([(LO, port)], n_coeffs=101, basis="complex", n_states=2, count=20, duration_s=1,
                       rate_hz=0, seed=0)
    assert stats.errors > 0 and stats.total == 20


def test_cli_prints_one_json_line(sink, capsys):
    port = sink.getsockname()[1]
    assert main(["--target", f"{LO}:{port}", "--count", "5", "--rate", "0", "--kinds", "random,state_past",
                 "--seed", "1"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and json.loads(out[0]) == {"sent": {"random": 3, "state_past": 2}, "errors": 0}
    assert main(["--target", f"{LO}:{port}", "--kinds", "random,bogus"]) == 2


def test_runs_as_a_module(sink):
    port = sink.getsockname()[1]
    r = subprocess.run([sys.executable, "-m", "channel.attack", "--target", f"{LO}:{port}", "--count", "3",
                        "--rate", "0", "--n-coeffs", "21", "--basis", "real"],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["sent"]["truncated"] == 1
