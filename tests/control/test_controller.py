"""The controller K (cosim/control/controller.py): L2 closed form, truncation, the random sampling, wiring.

References: np.linalg.lstsq on the stacked regularised system, a sort written here for the
truncation, binomial bounds for the sampling frequencies, and FISTA called on Φ, α assembled here
from the plant maps.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.model.basis import Basis, complex_to_real, sample_times
from cosim.control.controller import ControlSettings, Controller, group_sizes, truncate_groups
from cosim.model.dac import Dac
from cosim.control.fista import fista, lipschitz
from cosim.model.lti import PeriodModel, paper_plant

T = 2 * np.pi
M = 50
N = 2 * M + 1
L = 200


def reference(t):
    t = np.asarray(t, dtype=float)
    return np.sin(10 * t) + np.cos(5 * t)


def make(kind="real", seed=0, **settings):
    model = PeriodModel(paper_plant(), Dac(Basis(T, M, kind), "foh", L))
    return Controller(model, ControlSettings(**settings), reference, seed)


@pytest.fixture(scope="module")
def maps():
    """G (real and complex basis), H on both grids, computed from the plant model directly."""
    out = {}
    for grid in ("open", "closed"):
        times = sample_times(T, N, grid)
        for kind in ("real", "complex"):
            m = PeriodModel(paper_plant(), Dac(Basis(T, M, kind), "foh", L))
            out[grid, kind] = (m.G(times), m.H(times), times)
    return out


def lstsq_l2(G, b, mu2):
    """argmin ‖Gθ − b‖² + μ₂‖θ‖² as least squares on [G; √μ₂ I] θ ≈ [b; 0] (complex G allowed)."""
    n = G.shape[1]
    A = np.vstack([G, np.sqrt(mu2) * np.eye(n)])
    rhs = np.concatenate([b, np.zeros(n)]).astype(A.dtype)
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


X = np.array([0.4, -1.3])


# -- L2 ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("grid", ["open", "closed"])
@pytest.mark.parametrize("mu2", [5e-4, 1e-5, 0.3])
def test_l2_real_basis_is_regularised_least_squares(maps, grid, mu2):
    G, H, times = maps[grid, "real"]
    c = make("real", method="l2", mu2=mu2, grid=grid)
    for k in (0, 3):
        b = reference(k * T + times) - H @ X
        ref = lstsq_l2(G, b, mu2)
        got = c.step(k, X)
        # cond([G; √μ₂I]) ≤ ‖G‖/√μ₂ ≈ 1e2..1e3: lstsq and the normal-equation solve agree to ~1e-12
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.linalg.norm(ref))


@pytest.mark.parametrize("grid", ["open", "closed"])
def test_l2_complex_basis_conjugate_transpose(maps, grid):
    Gc, H, times = maps[grid, "complex"]
    mu2 = 5e-4
    c = make("complex", method="l2", mu2=mu2, grid=grid)
    b = reference(2 * T + times) - H @ X
    ref = lstsq_l2(Gc, b, mu2)   # complex least squares: (μ₂I + GᴴG)⁻¹Gᴴb
    got = c.step(2, X)
    assert np.iscomplexobj(got) and got.shape == (N,)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.linalg.norm(ref))
    # the minimiser of a real data term over C^N with conj-symmetric columns is conjugate-symmetric
    np.testing.assert_allclose(ref[::-1], np.conj(ref), rtol=0, atol=1e-9 * np.linalg.norm(ref))
    np.testing.assert_allclose(got[::-1], np.conj(got), rtol=0, atol=1e-15 * np.linalg.norm(ref))


def test_l2_integral_scaling_weights_the_stacked_system(maps):
    """cost_scale = 'integral': the L2 controller (all N points) weights G, H and r by w = √(T/N)."""
    G, H, times = maps["open", "real"]
    K, mu2 = 33, 5e-4
    c = make("real", method="l2", mu2=mu2, samples=K, cost_scale="integral", grid="open")
    w = math.sqrt(T / N)
    ref = lstsq_l2(w * G, w * (reference(times) - H @ X), mu2)
    np.testing.assert_allclose(c.step(0, X), ref, rtol=0, atol=1e-9 * np.linalg.norm(ref))


def test_l2_integral_scaling_approximates_the_integral():
    c = make("real", method="l2", cost_scale="integral", samples=33, grid="open")
    times = sample_times(T, N, "open")
    e = np.sin(3 * times) + 0.5 * np.cos(7 * times) + 0.2          # e ∈ V_M, so e² ∈ V_{2M}
    integral = T * (0.5 + 0.125 + 0.04)                               # ∫₀ᵀ e² dt, by hand
    # the rectangle rule on the open N-point grid is exact for trigonometric polynomials of degree
    # < N, so Σ (T/N) e(t_n)² equals the integral to rounding; weight² Σ e² must too (1e-9).
    assert c.weight ** 2 * np.sum(e * e) == pytest.approx(integral, rel=1e-9)


# -- truncation ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["real", "complex"])
@pytest.mark.parametrize("keep", [0, 1, 5, 20, 51, 200])
def test_truncate_groups_keeps_the_s_largest(kind, keep):
    rng = np.random.default_rng(keep)
    theta = rng.standard_normal(N)
    if kind == "real":
        groups = [[i] for i in range(N)]
    else:
        groups = [[0]] + [[2 * m - 1, 2 * m] for m in range(1, M + 1)]
    sizes = np.array([np.linalg.norm(theta[g]) for g in groups])
    order = sorted(range(len(groups)), key=lambda g: -sizes[g])   # magnitudes are distinct (random)
    kept = set(order[:keep])
    out = truncate_groups(theta, kind, keep)
    for g, idx in enumerate(groups):
        if g in kept:
            np.testing.assert_array_equal(out[idx], theta[idx])      # kept unchanged
        else:
            assert np.all(out[idx] == 0.0)
    assert np.count_nonzero(group_sizes(out, kind)) == min(keep, len(groups))
    np.testing.assert_array_equal(theta, np.random.default_rng(keep).standard_normal(N))  # input untouched


def test_truncate_groups_ties_lower_index_first():
    theta = np.array([1.0, -2.0, 2.0, 1.0, 2.0])
    np.testing.assert_array_equal(truncate_groups(theta, "real", 2), [0, -2.0, 2.0, 0, 0])
    # complex kind: groups |θ0| = 1, ‖(−2, 2)‖ = 2√2, ‖(1, 2)‖ = √5
    np.testing.assert_array_equal(truncate_groups(theta, "complex", 1), [0, -2.0, 2.0, 0, 0])
    np.testing.assert_array_equal(truncate_groups(theta, "complex", 2), [0, -2.0, 2.0, 1.0, 2.0])


# -- random sampling -----------------------------------------------------------------------------
def test_sample_sets_distinct_sorted_in_range_and_uniform():
    K, draws = 33, 6000
    c = make("real", seed=123, samples=K)
    counts = np.zeros(N, dtype=int)
    for _ in range(draws):
        idx = c.draw_samples()
        assert idx.shape == (K,)
        assert np.all(np.diff(idx) > 0)            # sorted and distinct
        assert idx[0] >= 0 and idx[-1] < N
        counts[idx] += 1
    # each index is in a draw with probability K/N: count ~ Binomial(draws, K/N).  A 5σ band for each
    # of the 101 counts fails by chance with probability < 101·6e-7 (and the seed is fixed).
    p = K / N
    sigma = math.sqrt(draws * p * (1 - p))
    assert np.all(np.abs(counts - draws * p) < 5 * sigma), (counts.min(), counts.max(), draws * p)
    # and not suspiciously flat either: the spread of the counts is that of a binomial (χ² test, 99.9%)
    chi2 = np.sum((counts - draws * p) ** 2) / (draws * p * (1 - p))
    assert 50 < chi2 < 160   # χ²_100 quantiles 0.05% / 99.95% ≈ 59 / 153 (the counts' sum is fixed)


@pytest.mark.parametrize("sampler", ["permutation", "choice"])
def test_sampler_conventions_draw_what_numpy_draws(sampler):
    """control.sampler: the sample sets are exactly those of the other implementation's convention, drawn
    from an independent generator with the same seed (so runs can be compared draw for draw)."""
    K, seed = 33, 11
    c = make("complex", seed=seed, samples=K, sampler=sampler, start="warm")
    _, samples = run_controller(c, periods=5)
    rng = np.random.default_rng(seed)
    draw = (lambda: rng.permutation(N)[:K]) if sampler == "permutation" else (lambda: rng.choice(N, K, replace=False))
    for got in samples:
        np.testing.assert_array_equal(got, np.sort(draw()))
    other = "choice" if sampler == "permutation" else "permutation"
    _, theirs = run_controller(make("complex", seed=seed, samples=K, sampler=other, start="warm"), periods=5)
    assert any(not np.array_equal(a, b) for a, b in zip(samples, theirs))      # the conventions differ


def run_controller(c, periods=6):
    """Feed the controller states from the exact period map; returns the θ sequence and sample sets."""
    model = PeriodModel(paper_plant(), Dac(Basis(T, M, "real"), "foh", L))
    x = X.copy()
    thetas, samples = [], []
    for k in range(periods):
        th = c.step(k, x)
        thetas.append(th)
        samples.append(c.last_samples.copy())
        x = model.A_T @ x + model.Gamma_T @ (complex_to_real(th) if np.iscomplexobj(th) else th)
    return thetas, samples


@pytest.mark.parametrize("kind", ["real", "complex"])
def test_seeded_determinism(kind):
    a, sa = run_controller(make(kind, seed=7, start="warm"))
    b, sb = run_controller(make(kind, seed=7, start="warm"))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    _, sc = run_controller(make(kind, seed=8, start="warm"))
    assert all(not np.array_equal(x, y) for x, y in zip(sa, sc))
    assert len({tuple(s) for s in sa}) == len(sa)   # redrawn every period


# -- the ℓ1 step wiring ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["real", "complex"])
@pytest.mark.parametrize("step", ["bound", "sampled"])
@pytest.mark.parametrize("start", ["cold", "warm"])
def test_l1_step_is_fista_on_sampled_problem(maps, kind, step, start):
    G, H, times = maps["open", "real"]
    s = dict(method="l1", samples=33, mu=0.002, iterations=10, start=start, step=step, grid="open")
    c = make(kind, seed=3, **s)
    prev = None
    for k in range(3):
        x = X * (k + 1)
        got = c.step(k, x)
        idx = c.last_samples
        Phi = G[idx]
        alpha = (reference(k * T + times) - H @ x)[idx]
        Lf = lipschitz(Phi) if step == "sampled" else lipschitz(G)
        theta0 = prev if (start == "warm" and prev is not None) else None
        ref = fista(Phi, alpha, 0.002, 10, Lf, theta0, groups=kind)
        got_r = complex_to_real(got) if kind == "complex" else got
        np.testing.assert_allclose(got_r, ref, rtol=0, atol=1e-12 * max(np.linalg.norm(ref), 1.0))
        prev = ref


def test_l2_truncated_keeps_as_many_groups_as_l1():
    kind = "complex"
    shadow = make(kind, seed=4, method="l1")
    trunc = make(kind, seed=4, method="l2-truncated")
    l2 = make(kind, seed=4, method="l2")
    for k in range(3):
        x = X * (1 + k)
        s = np.count_nonzero(group_sizes(complex_to_real(shadow.step(k, x)), kind))
        th = complex_to_real(trunc.step(k, x))
        assert trunc.last_l1_groups == s
        np.testing.assert_allclose(th, truncate_groups(complex_to_real(l2.step(k, x)), kind, s),
                                   rtol=0, atol=1e-13)


@pytest.mark.parametrize("cost_scale", ["nyquist", "integral"])
def test_l1_weighted_cost_is_the_written_problem_with_mu_over_w(maps, cost_scale):
    """A data-term weight w per sample is J1 as written with μ/w: same θ sequence (FISTA is
    invariant to scaling the objective, with the step scaled alike)."""
    G, H, times = maps["open", "real"]
    w = {"nyquist": T / N, "integral": T / 33}[cost_scale]
    weighted = make("complex", seed=5, method="l1", samples=33, mu=0.002, cost_scale=cost_scale, grid="open")
    written = make("complex", seed=5, method="l1", samples=33, mu=0.002 / w, cost_scale="sum", grid="open")
    for k in range(4):
        x = X * (k + 1)
        a, b = weighted.step(k, x), written.step(k, x)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(np.linalg.norm(b), 1.0))
