"""The reference sampled in blocks of periods (cosim.model.reference) is the per-period evaluation to the bit."""
import numpy as np
import pytest

from cosim.assemble import reference_function
from cosim.config import resolve
from cosim.model.reference import PeriodSamples
from cosim.verdict import reference_sq

T = 2 * np.pi / 50
OFFSETS = np.arange(801) * (T / 800)


def r(t):
    t = np.asarray(t, dtype=float)
    return 0.3 + np.sin(10.0 * t) + 0.5 * np.cos(5.0 * t)


@pytest.mark.parametrize("periods", [None, 101, 64, 1])
def test_rows_are_the_per_period_evaluation_bit_for_bit(periods):
    samples = PeriodSamples(r, T, OFFSETS, block=64, periods=periods)
    ks = [0, 1, 62, 63, 64, 65, 100, 7, 127, 128, 300, 99, 64, 5000]      # block edges, out of order, past the run
    for k in ks:
        row = samples(k)
        assert row.shape == OFFSETS.shape
        np.testing.assert_array_equal(row.view(np.int64), r(k * T + OFFSETS).view(np.int64), err_msg=f"k={k}")
        assert not row.flags.writeable


def test_a_clipped_block_evaluates_only_the_run():
    calls = []

    def counted(t):
        calls.append(np.shape(t))
        return r(t)
    samples = PeriodSamples(counted, T, OFFSETS, block=64, periods=101)
    for k in range(101):
        samples(k)
    assert calls == [(64, 801), (37, 801)]          # 101 periods' rows, not 128


def test_reference_energy_is_served_from_the_longest_run_asked():
    cfg = resolve("paper", overrides={"reference.offset": 0.125})    # a key of its own in the process
    long = reference_sq(cfg, 90)
    short = reference_sq(cfg, 30)
    assert short == long[:30]
    from cosim.assemble import build_plant_model
    from cosim.model.metrics import PeriodError
    _, basis, dac = build_plant_model(cfg)
    f, quad = reference_function(cfg), PeriodError(dac)
    direct = [quad(f(k * basis.period + dac.knot_times), None, None) for k in range(90)]
    assert long == direct
    other = reference_sq(cfg.replace(**{"dac.kind": "zoh"}), 30)          # ZOH splits the quadrature: its own key
    assert other != short
