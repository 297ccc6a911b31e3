"""Period maps with a delayed switch (cosim/model/delay.py) against quadrature of the convolution integral.

G_d(t): y(t) = ∫_d^t cᵀ e^{A(t−s)} b u(s) ds + D u(t) for t > d (0 for t ≤ d, the left limit), u the basis
function through the DAC; Γ_d: x(T) = ∫_d^T e^{A(T−s)} b u(s) ds.  Both by scipy.integrate.quad with the
impulse response from an eigendecomposition (the helpers of test_lti), a route the code does not use.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from cosim.model.basis import Basis
from cosim.model.dac import Dac
from cosim.model.delay import DelayedPeriodModel, last_value_row, pre_arrival_map, switch_knot
from cosim.model.lti import PeriodModel

from .test_lti import PLANTS, TIMES, L, M, T, basis_functions, held, impulse_response, model, rel

TAU = T / L
DELAYS = {"zero": 0.0, "on a knot": 3 * TAU, "between knots": 3.4 * TAU, "whole period": T}


def reference_G_post(plant, kind, dac_kind, times, d):
    h = impulse_response(plant)
    out = np.zeros((len(times), 2 * M + 1), dtype=complex if kind == "complex" else float)
    for j, f in enumerate(basis_functions(kind, T, M)):
        u = held(f, dac_kind, T, L)
        for row, t in enumerate(times):
            if d > 0 and t <= d:
                continue
            pts = [p for p in np.arange(1, L) * TAU if d < p < t] if dac_kind != "ideal" else None
            val = 0j
            for g, unit in ((np.real, 1.0), (np.imag, 1j)) if kind == "complex" else ((np.real, 1.0),):
                integral = quad(lambda s: h(t - s) * g(u(s)), d, t, points=pts, limit=400,
                                epsabs=1e-13, epsrel=1e-13)[0] if t > d else 0.0
                val += unit * (integral + plant.d * g(u(t)))
            out[row, j] = val if kind == "complex" else val.real
    return out


def reference_Gamma_post(plant, dac_kind, d):
    """x(T) for the real basis functions switched on at d, one state component at a time."""
    lam, V = np.linalg.eig(plant.A)
    w = np.linalg.solve(V, plant.b)
    out = np.zeros((plant.n_states, 2 * M + 1))
    for j, f in enumerate(basis_functions("real", T, M)):
        u = held(f, dac_kind, T, L)
        pts = [p for p in np.arange(1, L) * TAU if d < p < T] if dac_kind != "ideal" else None
        for i in range(plant.n_states):
            def g(s, i=i):
                return float(np.real((V[i] * np.exp(lam * (T - s)) * w).sum()) * u(s))
            out[i, j] = quad(g, d, T, points=pts, limit=400, epsabs=1e-13, epsrel=1e-13)[0] if d < T else 0.0
    return out


@pytest.mark.parametrize("d_name", list(DELAYS))
@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
@pytest.mark.parametrize("name", ["paper", "third-order-d"])
def test_G_post_against_quadrature(name, dac_kind, d_name):
    d = DELAYS[d_name]
    plant = PLANTS[name]
    m = model(plant, "real", dac_kind)
    got = DelayedPeriodModel(m).G_post(TIMES, d)
    ref = reference_G_post(plant, "real", dac_kind, TIMES, d)
    scale = np.max(np.abs(m.G(TIMES)))           # relative to the undelayed map (G_d is 0 at d = T)
    assert np.max(np.abs(got - ref)) < 1e-8 * scale
    if d == 0:
        assert np.array_equal(got, m.G(TIMES))    # no delay: today's G, exactly


@pytest.mark.parametrize("dac_kind", ["ideal", "foh"])
def test_G_post_complex_basis(dac_kind):
    plant = PLANTS["paper"]
    m = model(plant, "complex", dac_kind)
    got = DelayedPeriodModel(m).G_post(TIMES, 3.4 * TAU)
    assert rel(got, reference_G_post(plant, "complex", dac_kind, TIMES, 3.4 * TAU)) < 1e-8


@pytest.mark.parametrize("d_name", list(DELAYS))
@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
def test_Gamma_post_against_quadrature(dac_kind, d_name):
    d = DELAYS[d_name]
    plant = PLANTS["paper"]
    m = model(plant, "real", dac_kind)
    got = DelayedPeriodModel(m).Gamma_post(d)
    assert np.max(np.abs(got - reference_Gamma_post(plant, dac_kind, d))) < 1e-8 * np.max(np.abs(m.Gamma_T))


@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
def test_knot_maps_equal_the_general_maps(dac_kind):
    """post_on_knots (powers of e^{Aτ}, what the exact plant uses) against G_post/Γ_post at d = jτ."""
    plant = PLANTS["third-order-d"]
    m = model(plant, "real", dac_kind)
    dm = DelayedPeriodModel(m)
    knots = m.dac.knot_times
    G_knots = m.G(knots)
    theta = np.random.default_rng(0).normal(size=2 * M + 1)
    for j in (0, 1, 3, L - 1, L):
        y, x_end = dm.post_on_knots(j, theta, G_knots)
        np.testing.assert_allclose(y, dm.G_post(knots, j * TAU) @ theta, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x_end, dm.Gamma_post(j * TAU) @ theta, rtol=0, atol=1e-12)


def test_switch_knot_rounds_up_to_the_next_communication_point():
    assert switch_knot(0.0, TAU, L) == 0
    assert switch_knot(3 * TAU, TAU, L) == 3                 # on a knot: that knot
    assert switch_knot(3 * TAU * (1 + 1e-12), TAU, L) == 3   # float noise of a sum of delays
    assert switch_knot(3.01 * TAU, TAU, L) == 4
    assert switch_knot(T * 1.5, TAU, L) == L
    assert switch_knot(float("inf"), TAU, L) == L


@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
def test_pre_arrival_vectors_play_what_the_rules_say(dac_kind):
    """hold: θ_prev itself; zero: nothing; last_value: the constant u_prev(T⁻) through the same DAC."""
    dac = Dac(Basis(T, M, "real"), dac_kind, L)
    theta = np.random.default_rng(1).normal(size=2 * M + 1)
    np.testing.assert_array_equal(pre_arrival_map(dac, "hold") @ theta, theta)
    assert not np.any(pre_arrival_map(dac, "zero") @ theta)
    const = pre_arrival_map(dac, "last_value") @ theta
    end = dac.input_at(theta, np.array([T]))[0]             # the program's last value (left limit at T)
    assert last_value_row(dac) @ theta == pytest.approx(end, rel=1e-12)
    np.testing.assert_allclose(dac.input_at(const, np.linspace(0, T, 17)), end, rtol=1e-12)
    P = pre_arrival_map(dac, "last_value")
    np.testing.assert_allclose(P @ const, const, rtol=1e-12)     # held again: the same constant
    with pytest.raises(ValueError, match="pre-arrival rule"):
        pre_arrival_map(dac, "continue")


def test_period_model_state_is_the_knot_state():
    m = PeriodModel(PLANTS["paper"], Dac(Basis(T, M, "real"), "foh", L))
    np.testing.assert_allclose(m.state(T), m.Gamma_T, rtol=0, atol=1e-14)
    assert not np.any(m.state(0.0))
