"""The DAC: hold waveforms against their definitions, and the scalar evaluator against input_at."""
import math

import numpy as np
import pytest

from cosim.model.basis import Basis
from cosim.model.dac import Dac

T, M, L = 2 * np.pi, 6, 40


def dac(kind):
    return Dac(Basis(T, M, "real"), kind, L)


@pytest.fixture
def theta():
    return np.random.default_rng(3).standard_normal(2 * M + 1)


@pytest.mark.parametrize("kind", ["zoh", "foh"])
def test_hold_waveform_against_its_definition(kind, theta):
    d = dac(kind)
    basis = Basis(T, M, "real")
    tau = T / L
    knots = basis.synthesize(theta, np.arange(L + 1) * tau)
    rng = np.random.default_rng(0)
    i = rng.integers(0, L, 50)
    frac = rng.uniform(0.01, 0.99, 50)
    t = (i + frac) * tau                              # strictly inside segment i
    expected = knots[i] if kind == "zoh" else knots[i] + (knots[i + 1] - knots[i]) * frac
    np.testing.assert_allclose(d.input_at(theta, t), expected, rtol=0, atol=1e-12)
    # a knot iτ (i ≥ 1) is the end of segment i−1 (left limit); t = 0 starts segment 0
    j = np.arange(1, L + 1)
    left = knots[j - 1] if kind == "zoh" else knots[j]
    np.testing.assert_allclose(d.input_at(theta, j * tau), left, rtol=0, atol=1e-12)
    assert d.input_at(theta, np.array([0.0]))[0] == pytest.approx(knots[0], abs=1e-12)


@pytest.mark.parametrize("kind", ["ideal", "zoh", "foh"])
def test_scalar_evaluator_equals_input_at(kind, theta):
    d = dac(kind)
    u = d.evaluator(theta)
    tau = T / L
    times = np.concatenate([np.random.default_rng(1).uniform(0, T, 200), np.arange(L + 1) * tau])
    got = np.array([u(float(t)) for t in times])
    np.testing.assert_allclose(got, d.input_at(theta, times), rtol=0, atol=1e-12 * max(1.0, np.abs(got).max()))


def test_ideal_dac_is_the_band_limited_sum(theta):
    t = np.linspace(0, T, 17)
    expected = theta[0] / math.sqrt(T) + sum(
        math.sqrt(2 / T) * (theta[2 * m - 1] * np.cos(m * t) + theta[2 * m] * np.sin(m * t)) for m in range(1, M + 1))
    np.testing.assert_allclose(dac("ideal").input_at(theta, t), expected, rtol=0, atol=1e-12)
