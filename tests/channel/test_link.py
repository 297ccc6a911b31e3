"""Tests of the simulated-time link model (channel.link)."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from channel.link import Delivery, Fate, Link, LinkConfig

SIGMAS = 4.5  # width of the statistical acceptance bands


def within_binomial(k: int, n: int, p: float) -> bool:
    return abs(k - n * p) <= SIGMAS * math.sqrt(n * p * (1 - p))


def run(cfg: LinkConfig, n: int, period: float = 0.01, size: int = 40) -> tuple[Link, list[Delivery]]:
    link = Link(cfg)
    for k in range(n):
        link.send(k * period, k.to_bytes(4, "big") + bytes(size - 4), tag=k)
    return link, link.deliver_until(math.inf)


def test_ideal_delivers_instantly_and_exactly_once():
    link = Link.ideal()
    assert link.cfg.is_ideal
    for k in range(5):
        t = k * 0.1
        link.send(t, b"frame%d" % k, tag=k)
        (d,) = link.deliver_until(t)
        assert (d.id, d.t_sent, d.t_arrival, d.data, d.duplicate, d.corrupted, d.tag) == (
            k, t, t, b"frame%d" % k, False, False, k)
    assert link.deliver_until(math.inf) == []
    assert link.stats.delivered == 5 and link.stats.lost == 0 and link.stats.in_flight == 0


def test_serialisation_delay_exact_for_single_datagram():
    link = Link(LinkConfig(rate_bps=9600, delay_s=0.1))
    link.send(2.0, bytes(50))
    assert link.deliver_until(2.0 + 0.165 - 1e-9) == []
    (d,) = link.deliver_until(3.0)
    assert d.t_arrival == pytest.approx(2.0 + (50 + 28) * 8 / 9600 + 0.1, rel=0, abs=1e-12)
    assert link.stats.bits_on_wire == (50 + 28) * 8


def test_back_to_back_datagrams_use_integer_bit_counts():
    # 1000 datagrams sent at once: the k-th ends at exactly k*(L+28)*8/rate, no accumulated drift.
    link, out = run(LinkConfig(rate_bps=1e4), 1000, period=0.0, size=97)
    for k, d in enumerate(out):
        assert d.t_arrival == (k + 1) * (97 + 28) * 8 / 1e4


@settings(max_examples=60, deadline=None)
@given(
    rate=st.floats(1e3, 1e6),
    sizes=st.lists(st.integers(0, 300), min_size=1, max_size=80),
    gaps=st.lists(st.floats(0, 0.05), min_size=80, max_size=80),
    queue=st.one_of(st.none(), st.integers(0, 2000)),
)
def test_rate_never_exceeded(rate, sizes, gaps, queue):
    link = Link(LinkConfig(rate_bps=rate, queue_bytes=queue))
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    for k, size in enumerate(sizes):
        link.send(float(t[k]), bytes(size))
    out = link.deliver_until(math.inf)  # delay 0: arrival = end of transmission
    bits = np.array([(len(d.data) + 28) * 8 for d in out], dtype=float)
    end = np.array([d.t_arrival for d in out])
    # Bits finishing in any window [end_i, end_j] <= rate * window + one datagram (the one ending at end_i).
    cum = np.cumsum(bits)
    a = cum - rate * end  # S_j - rate*e_j
    b = cum - bits - rate * end  # S_{i-1} - rate*e_i
    worst = np.max(a - np.minimum.accumulate(b))
    assert worst <= bits.max() + 1e-6 * cum[-1]


def test_bounded_queue_drops_when_overfull():
    # 72-byte frames + 28 = 100 wire bytes = 0.1 s at 8000 bit/s; the queue holds two waiting datagrams.
    link = Link(LinkConfig(rate_bps=8000, queue_bytes=250))
    ids = [link.send(0.0, bytes(72)) for _ in range(5)]
    assert [link.fate(i) for i in ids] == [Fate("in_flight")] * 3 + [Fate("lost", "queue")] * 2
    assert link.stats.lost_queue == 2 and link.stats.bytes_on_wire == 300
    # At 0.15 the second is in service and only the third is waiting: room for one more, not two.
    a, b = link.send(0.15, bytes(72)), link.send(0.15, bytes(72))
    assert link.fate(a) == Fate("in_flight") and link.fate(b) == Fate("lost", "queue")
    out = link.deliver_until(math.inf)
    assert [d.id for d in out] == [0, 1, 2, a]
    assert [d.t_arrival for d in out] == pytest.approx([0.1, 0.2, 0.3, 0.4], abs=1e-12)
    assert link.stats.balanced and link.stats.in_flight == 0


def test_loss_rate_within_binomial_bounds():
    n, p = 20_000, 0.2
    link, out = run(LinkConfig(loss=p, seed=7), n)
    s = link.stats
    assert within_binomial(s.lost_random, n, p), s
    assert s.lost == s.lost_random and s.delivered == len(out) == n - s.lost
    # A lost datagram was sent in flight: it still used the line.
    assert s.bytes_on_wire == n * (40 + 28)


def test_gilbert_elliott_mean_burst_length():
    p_gb, p_bg, n = 0.05, 0.25, 50_000
    link, out = run(LinkConfig(burst=(p_gb, p_bg), loss=0.0, loss_bad=1.0, seed=3), n)
    got = np.zeros(n, dtype=bool)
    got[[d.id for d in out]] = True
    # Runs of consecutive losses (loss=0 in the good state, so runs are exactly bad-state sojourns).
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~got).astype(int), [0]])))
    bursts = edges[1::2] - edges[::2]
    mean, sd = 1 / p_bg, math.sqrt(1 - p_bg) / p_bg  # geometric sojourn
    assert abs(bursts.mean() - mean) <= SIGMAS * sd / math.sqrt(len(bursts)), (bursts.mean(), len(bursts))
    assert link.stats.lost_burst == (~got).sum() and link.stats.lost_random == 0
    pi_bad = p_gb / (p_gb + p_bg)
    assert abs(link.stats.lost_burst / n - pi_bad) < 0.02


def test_fifo_without_reorder_even_with_large_jitter():
    link, out = run(LinkConfig(rate_bps=1e5, delay_s=0.05, jitter_s=0.2, loss=0.1, seed=1), 2000, period=0.001)
    ids = [d.id for d in out]
    assert ids == sorted(ids) and link.stats.reordered == 0
    assert all(d.t_arrival >= d.t_sent + 0.05 for d in out)


def test_reorder_fraction_and_overtaking():
    n, p = 20_000, 0.1
    link, out = run(LinkConfig(delay_s=0.02, reorder=p, reorder_delay_s=0.035, seed=5), n)
    assert within_binomial(link.stats.reordered, n, p)
    ids = [d.id for d in out]
    overtaken = sum(1 for a, b in zip(ids, ids[1:]) if a > b)
    assert overtaken > 0.5 * link.stats.reordered  # later datagrams really do overtake held ones
    held = {d.id for d in out if d.t_arrival > d.t_sent + 0.02 + 1e-9}
    assert len(held) == link.stats.reordered


def test_duplicates_as_configured():
    n, p = 20_000, 0.1
    link, out = run(LinkConfig(duplicate=p, duplicate_delay_s=0.003, delay_s=0.01, seed=2), n)
    copies = [d for d in out if d.duplicate]
    assert within_binomial(len(copies), n, p) and link.stats.duplicated == len(copies)
    first = {d.id: d for d in out if not d.duplicate}
    assert len(first) == n == link.stats.delivered  # copies are not counted as deliveries
    for c in copies:
        assert c.data == first[c.id].data and c.t_arrival == pytest.approx(first[c.id].t_arrival + 0.003)
    assert run(LinkConfig(seed=2), 1000)[0].stats.duplicated == 0


def test_corruption_flips_exactly_one_bit():
    n, p = 20_000, 0.3
    link, out = run(LinkConfig(corrupt=p, seed=4), n)
    flips = []
    for d in out:
        sent = d.id.to_bytes(4, "big") + bytes(36)
        diff = sum(bin(x ^ y).count("1") for x, y in zip(sent, d.data))
        assert diff == (1 if d.corrupted else 0)
        if d.corrupted:
            flips.append(next(i * 8 + (x ^ y).bit_length() - 1
                              for i, (x, y) in enumerate(zip(sent, d.data)) if x != y))
    assert within_binomial(link.stats.corrupted, n, p) and link.stats.corrupted == len(flips)
    counts = np.bincount(flips, minlength=320)  # bit position roughly uniform over the 40 bytes
    assert counts.min() > 0 and counts.max() < 3 * len(flips) / 320


def test_seeded_determinism():
    cfg = LinkConfig(rate_bps=2e4, delay_s=0.01, jitter_s=0.02, loss=0.2, duplicate=0.05, reorder=0.05,
                     reorder_delay_s=0.03, corrupt=0.05, queue_bytes=400, seed=11)
    _, a = run(cfg, 1000, period=0.002)
    _, b = run(cfg, 1000, period=0.002)
    _, c = run(dataclasses.replace(cfg, seed=12), 1000, period=0.002)
    assert a == b and a != c


def test_common_random_numbers_keep_loss_pattern():
    # Every datagram draws the same uniforms, so adding duplication does not change which ones are lost.
    ids = lambda out: {d.id for d in out}  # noqa: E731
    assert ids(run(LinkConfig(loss=0.3, seed=9), 500)[1]) == ids(
        run(LinkConfig(loss=0.3, duplicate=0.5, seed=9), 500)[1])


configs = st.builds(
    LinkConfig,
    rate_bps=st.one_of(st.none(), st.floats(2e3, 1e5)),
    queue_bytes=st.one_of(st.none(), st.integers(0, 600)),
    delay_s=st.floats(0, 0.05),
    jitter_s=st.floats(0, 0.05),
    loss=st.floats(0, 0.5),
    burst=st.one_of(st.none(), st.tuples(st.floats(0, 0.3), st.floats(0.1, 1))),
    duplicate=st.floats(0, 0.3),
    duplicate_delay_s=st.floats(0, 0.01),
    reorder=st.floats(0, 0.3),
    reorder_delay_s=st.floats(0, 0.05),
    corrupt=st.floats(0, 0.3),
    seed=st.integers(0, 2**32),
)


@settings(max_examples=80, deadline=None)
@given(cfg=configs, gaps=st.lists(st.floats(0, 0.02), min_size=1, max_size=60),
       polls=st.lists(st.floats(0, 1), min_size=60, max_size=60))
def test_deliver_until_granularity_independent_and_ledger_balances(cfg, gaps, polls):
    times = np.cumsum(gaps).tolist()
    coarse = Link(cfg)
    for k, t in enumerate(times):
        coarse.send(t, bytes(k % 50 + 1), tag=k)
    coarse_out = coarse.deliver_until(math.inf)

    fine, fine_out = Link(cfg), []
    for k, t in enumerate(times):
        fine.send(t, bytes(k % 50 + 1), tag=k)
        t_next = times[k + 1] if k + 1 < len(times) else t + 0.2
        for frac in sorted(polls[:3 + k % 5]):  # a few polls between this send and the next
            fine_out += fine.deliver_until(t + frac * (t_next - t))
            s = fine.stats
            assert s.balanced and fine.ledger() == {"delivered": s.delivered, "lost": s.lost,
                                                    "in_flight": s.in_flight}
    fine_out += fine.deliver_until(math.inf)

    assert fine_out == coarse_out and fine.stats == coarse.stats
    s = coarse.stats
    assert s.balanced and s.in_flight == 0 and s.sent == len(times)
    assert [d.t_arrival for d in coarse_out] == sorted(d.t_arrival for d in coarse_out)
    assert sum(not d.duplicate for d in coarse_out) == s.delivered
    assert all(coarse.fate(i).state in ("delivered", "lost") for i in range(len(times)))


def test_loss_settles_at_would_be_arrival():
    link = Link(LinkConfig(delay_s=1.0, loss=1.0))
    i = link.send(0.0, b"x")
    assert link.deliver_until(0.999) == [] and link.fate(i) == Fate("in_flight")
    assert link.stats.in_flight == 1 and link.stats.balanced
    assert link.deliver_until(1.0) == [] and link.fate(i) == Fate("lost", "random")
    assert link.stats.in_flight == 0 and link.stats.lost == 1


def test_send_in_the_past_rejected():
    link = Link(LinkConfig(delay_s=0.1))
    link.send(1.0, b"a")
    with pytest.raises(ValueError, match="previous send"):
        link.send(0.5, b"b")
    link.deliver_until(2.0)
    with pytest.raises(ValueError, match="horizon"):
        link.send(1.5, b"c")


@pytest.mark.parametrize("field, value", [("loss", 1.5), ("rate_bps", 0.0), ("delay_s", -1.0),
                                          ("queue_bytes", -1), ("burst", (0.1, 2.0)), ("overhead_bytes", 2.5)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"LinkConfig.{field}="):
        LinkConfig(**{field: value})


def test_the_fate_ledger_stays_bounded_and_still_tallies_every_datagram():
    """A long lossy run: fates are kept for a window of ids, the rest only counted (before: a list and a dict
    that grew by every datagram, 9 and 84 bytes each)."""
    from channel.link import FATE_WINDOW
    link = Link(LinkConfig(loss=0.5, delay_s=0.001, seed=4))
    n = 3 * FATE_WINDOW
    for i in range(n):
        link.send(i * 1e-3, b"x" * 20)
        if i % 1000 == 999:
            link.deliver_until(i * 1e-3)
    link.deliver_until(n * 1e-3 + 1)
    assert len(link._fates) <= FATE_WINDOW and len(link._causes) <= FATE_WINDOW
    tally, stats = link.ledger(), link.stats
    assert tally["delivered"] == stats.delivered and tally["lost"] == stats.lost and sum(tally.values()) == n
    assert link.fate(n - 1).state in ("delivered", "lost")
    with pytest.raises(KeyError, match="forgotten"):
        link.fate(0)
