"""The shared medium (channel/medium.py): each kind against a timeline computed by hand, and the rules every
kind keeps (one fate per frame, never two frames on the line, nothing before its send) on random traffic.

The hand timelines use 8000 bit/s and no header bytes, so a frame of n bytes takes n ms on the line.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from channel.medium import KINDS, Medium, MediumConfig

MS = 1e-3


def medium(kind, stations, **kw):
    return Medium(MediumConfig(kind=kind, rate_bps=8000.0, overhead_bytes=0, **kw), stations)


def spans(m):
    """(station, start, end, arrival, fate, cause) per frame, in ms, rounded to 1e-9 ms."""
    r = lambda v: None if v is None else round(v / MS, 9)
    return [(f.station, r(f.t_start), r(f.t_end), r(f.t_arrival), f.fate, f.cause) for f in m.timeline()]


def settle(m):
    for p in m._ports.values():
        p.deliver_until(math.inf)
    assert m.check_timeline() == []


def test_shared_fifo_queues_everyone_in_send_order():
    m = medium("shared_fifo", 2, delay_s=1 * MS)
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.0, bytes(10))
    b.send(2 * MS, bytes(5))
    a.send(4 * MS, bytes(5))
    settle(m)
    assert spans(m) == [(0, 0, 10, 11, "delivered", None), (1, 10, 15, 16, "delivered", None),
                        (0, 15, 20, 21, "delivered", None)]
    assert [d.t_arrival for d in b.deliver_until(1)] == []          # already delivered above
    assert m.timeline()[1].queueing_s == pytest.approx(8 * MS) and m.timeline()[1].transmission_s == pytest.approx(5 * MS)


def test_priority_serves_the_highest_waiting_frame_when_the_line_frees():
    m = medium("priority", 2, priorities=(1, 0))                    # loop 1 first, as a lower CAN id
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.0, bytes(10))                                          # idle line: starts at once
    a.send(1 * MS, bytes(5))
    b.send(2 * MS, bytes(5))                                        # overtakes the waiting frame of loop 0
    settle(m)
    assert spans(m) == [(0, 0, 10, 10, "delivered", None), (0, 15, 20, 20, "delivered", None),
                        (1, 10, 15, 15, "delivered", None)]


def test_edf_serves_the_earliest_deadline():
    m = medium("priority", 2, policy="edf")
    a, b = m.port(0, "control"), m.port(1, "control")
    a.deadline_s, b.deadline_s = 100 * MS, 50 * MS
    a.send(0.0, bytes(10))
    a.send(1 * MS, bytes(5))                                        # deadline 101 ms
    b.send(2 * MS, bytes(5))                                        # deadline 52 ms: first
    settle(m)
    assert [s[1] for s in spans(m)] == [0, 15, 10]


def test_tdma_waits_for_its_own_slots_and_cuts_frames_into_slot_sized_fragments():
    m = medium("tdma", 2, slot_s=4 * MS)                            # a slot carries 32 bits = 4 bytes
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.0, bytes(10))                                          # slots 0, 2, 4 (4 + 4 + 2 bytes)
    b.send(1 * MS, bytes(4))                                        # its first slot: 1, at 4 ms
    a.send(1.5 * MS, bytes(1))                                      # after a's first frame: slot 6
    settle(m)
    assert spans(m) == [(0, 0, 18, 18, "delivered", None), (1, 4, 8, 8, "delivered", None),
                        (0, 24, 25, 25, "delivered", None)]


def test_round_robin_passes_the_token_and_sends_one_frame_per_visit():
    m = medium("round_robin", 3, token_s=1 * MS)
    c, a = m.port(2, "control"), m.port(0, "control")
    c.send(0.0, bytes(5))
    a.send(0.5 * MS, bytes(5))
    a.send(0.6 * MS, bytes(1))
    settle(m)
    # token: loop 0 at 0 (nothing sent yet), 1 at 1 ms, 2 at 2 ms sends [2, 7), 0 at 8 sends [8, 13),
    # 1 at 14, 2 at 15, 0 at 16 sends its second frame [16, 17)
    assert [s[1:3] for s in spans(m)] == [(2, 7), (8, 13), (16, 17)]


def test_round_robin_skips_idle_cycles():
    m = medium("round_robin", 2, token_s=1 * MS)
    p = m.port(1, "control")
    p.send(1000.0005, bytes(1))                                     # the token circulates for 1000 s first
    settle(m)
    (f,) = m.timeline()
    assert f.t_start == pytest.approx(1000 + 1 * MS) and f.t_start >= f.t_sent     # loop 1's visits: odd ms


def test_csma_alone_waits_for_the_slot_and_for_the_medium():
    m = medium("csma", 2, slot_s=1 * MS)
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.4 * MS, bytes(3))                                      # ready at the boundary 1 ms: [1, 4)
    b.send(1.5 * MS, bytes(2))                                      # ready at 2 ms, the medium busy until 4
    settle(m)
    assert [s[1:3] for s in spans(m)] == [(1, 4), (4, 6)]


def test_csma_collides_and_drops_after_max_attempts():
    m = medium("csma", 2, slot_s=1 * MS, max_attempts=1)
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.0, bytes(2))
    b.send(0.0, bytes(2))
    settle(m)
    assert [(f.fate, f.cause, f.collisions) for f in m.timeline()] == [("lost", "collision", [0.0])] * 2
    assert a.fate(0).cause == "collision" and a.stats.lost == 1


def test_csma_backs_off_after_a_collision_then_both_get_through():
    m = medium("csma", 2, slot_s=1 * MS, seed=3)
    a, b = m.port(0, "control"), m.port(1, "control")
    a.send(0.0, bytes(2))
    b.send(0.0, bytes(2))
    settle(m)
    fa, fb = m.timeline()
    assert fa.collisions[0] == fb.collisions[0] == 0.0 and fa.fate == fb.fate == "delivered"
    assert fa.t_start >= 1 * MS and fb.t_start >= 1 * MS     # after the one-slot collision


def test_try_once_discard_sends_the_largest_error_and_drops_the_rest():
    m = medium("try_once_discard", 3, slot_s=1 * MS)
    ports = [m.port(i, "control") for i in range(3)]
    for p, err in zip(ports, (1.0, 2.0, 0.5)):
        p.error = err
        p.send(0.2 * MS, bytes(1))
    settle(m)
    assert spans(m) == [(0, None, None, None, "lost", "discarded"), (1, 1, 2, 2, "delivered", None),
                        (2, None, None, None, "lost", "discarded")]
    assert ports[0].fate(0).cause == "discarded"


def test_port_time_is_the_station_time_and_a_zero_delay_arrival_is_exact():
    """A loop at phase 0.3 s sends at its kT: on an infinitely fast medium it has the frame at kT exactly."""
    m = Medium(MediumConfig(kind="shared_fifo"), 1)
    p = m.port(0, "control", phase_s=0.3)
    t = 7 * 2 * np.pi
    p.send(t, b"abc")
    (d,) = p.deliver_until(t)
    assert d.t_arrival == t and d.t_sent == t and p.fate(0).state == "delivered"


@pytest.mark.parametrize("kind", KINDS)
def test_every_frame_ends_as_one_fate_and_the_line_is_never_busy_twice(kind):
    rng = np.random.default_rng(7)
    kw = {"slot_s": 2 * MS} if kind in ("tdma", "csma", "try_once_discard") else {}
    kw |= {"token_s": 0.5 * MS} if kind == "round_robin" else {}
    m = Medium(MediumConfig(kind=kind, rate_bps=20_000.0, loss=0.1, delay_s=1 * MS, jitter_s=1 * MS, seed=1,
                            **kw), 4)
    ports = [m.port(i, d) for i in range(4) for d in ("state", "control")]
    t = 0.0
    for _ in range(400):
        t += float(rng.exponential(3 * MS))
        p = ports[int(rng.integers(len(ports)))]
        p.error = float(rng.random())
        p.send(t - p.phase_s, bytes(int(rng.integers(1, 60))))
        if rng.random() < 0.2:
            for q in ports:
                q.deliver_until(t)
    settle(m)
    tl = m.timeline()
    assert len(tl) == 400 and all(f.fate in ("delivered", "lost") for f in tl)
    for p in ports:
        s = p.stats
        assert s.sent == s.delivered + s.lost and s.in_flight == 0
    assert sum(p.stats.sent for p in ports) == 400
    t_end = max(f.t_end for f in tl if f.t_end is not None)
    assert 0 < m.utilisation(t_end) <= 1.0 + 1e-9


@pytest.mark.parametrize("over, words", [
    (dict(kind="token_ring"), "medium.kind = 'token_ring'"),
    (dict(rate_bps=0.0), "medium.rate_bps = 0.0"),
    (dict(kind="tdma", rate_bps=8000.0), "medium.slot_s = None"),
    (dict(kind="tdma", rate_bps=8000.0, slot_s=0.01, cycle=(0, 0)), "gives loops [1] no slot"),
    (dict(kind="tdma", rate_bps=8000.0, slot_s=0.0005), "a slot carries 4 bits"),
    (dict(kind="round_robin"), "medium.token_s = 0.0"),
    (dict(kind="priority", priorities=(1,)), "one priority per loop (2)"),
    (dict(kind="csma", slot_s=0.001), "needs a finite rate"),
])
def test_bad_media_are_named(over, words):
    with pytest.raises(ValueError, match=None) as err:
        Medium(MediumConfig(**over), 2)
    assert words in str(err.value), str(err.value)
