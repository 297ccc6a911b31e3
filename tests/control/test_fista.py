"""FISTA and its proximal maps (cosim/control/fista.py) against independent solvers and optimality conditions.

* prox maps: the definition argmin_v ½‖v − z‖² + thr·g(v) by brute force and scipy.optimize;
* the ℓ1 problem: scipy.optimize.minimize(L-BFGS-B) on the split θ = p − n, p, n ≥ 0;
* the paper's complex ℓ1 problem: a plain complex-arithmetic FISTA written here (θ ∈ C^N);
* KKT conditions of the converged solution.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from cosim.model.basis import Basis, real_to_complex, sample_times
from cosim.model.dac import Dac
from cosim.control.fista import fista, lipschitz, objective, pair_threshold, soft_threshold
from cosim.model.lti import PeriodModel, paper_plant

SQRT2 = np.sqrt(2.0)


def F_real(Phi, alpha, mu, theta):
    r = Phi @ theta - alpha
    return float(r @ r + mu * np.sum(np.abs(theta)))


def F_group(Phi, alpha, mu, theta):
    """‖Φθ − α‖² + μ(|θ₀| + √2 Σ_m ‖(θ_{2m−1}, θ_{2m})‖)  (the complex ℓ1 in real coordinates)."""
    r = Phi @ theta - alpha
    return float(r @ r + mu * (abs(theta[0]) + SQRT2 * np.sum(np.hypot(theta[1::2], theta[2::2]))))


def problem(seed, K=10, N=15, frac=0.15):
    rng = np.random.default_rng(seed)
    Phi = rng.standard_normal((K, N))
    alpha = rng.standard_normal(K)
    mu = frac * np.max(np.abs(2 * Phi.T @ alpha))  # μ < ‖2Φᵀα‖∞: the solution is not zero
    return Phi, alpha, mu


# -- proximal maps ------------------------------------------------------------------------------
def test_soft_threshold_closed_form_and_definition():
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(-3, 3, 40), [0.0, 0.7, -0.7, 0.69999, 2.0]])
    thr = 0.7
    z_before = z.copy()
    got = soft_threshold(z, thr)
    np.testing.assert_array_equal(z, z_before)  # input untouched
    np.testing.assert_allclose(got, np.sign(z) * np.maximum(np.abs(z) - thr, 0.0), rtol=0, atol=1e-15)
    # the definition, per coordinate: a bounded scalar minimiser of the convex ½(v − z)² + thr|v|
    for zi, gi in zip(z, got):
        res = minimize_scalar(lambda v: 0.5 * (v - zi) ** 2 + thr * abs(v), bounds=(zi - 4, zi + 4),
                              method="bounded", options={"xatol": 1e-10})
        assert abs(res.x - gi) < 1e-7  # xatol 1e-10 on a 1-strongly-convex function
    # brute force on a grid of spacing 1e-4: no grid point beats the closed form
    grid = np.linspace(-4, 4, 80001)
    for zi, gi in zip(z[:10], got[:10]):
        f = 0.5 * (grid - zi) ** 2 + thr * np.abs(grid)
        assert 0.5 * (gi - zi) ** 2 + thr * abs(gi) <= f.min() + 1e-15
        assert abs(grid[np.argmin(f)] - gi) <= 1e-4
    out = np.empty_like(z)
    assert soft_threshold(z, thr, out=out) is out
    np.testing.assert_array_equal(out, got)
    np.testing.assert_array_equal(soft_threshold(z, 0.0), z)


def test_pair_threshold_closed_form():
    """θ₀: scalar soft threshold; each pair: v·max(0, 1 − √2 thr/‖v‖) (group weight √2)."""
    rng = np.random.default_rng(2)
    M = 6
    z = rng.standard_normal(2 * M + 1)
    z[3:5] = 0.0            # a zero pair
    z[5:7] = [0.3, -0.2]    # a pair inside the threshold ball (‖·‖ = 0.36 < √2·0.5)
    thr = 0.5
    got = pair_threshold(z, thr)
    ref = np.empty_like(z)
    ref[0] = np.sign(z[0]) * max(abs(z[0]) - thr, 0)
    for m in range(1, M + 1):
        v = z[2 * m - 1:2 * m + 1]
        n = np.linalg.norm(v)
        ref[2 * m - 1:2 * m + 1] = 0.0 if n == 0 else v * max(0.0, 1 - SQRT2 * thr / n)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
    assert np.all(got[3:7] == 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_threshold_is_the_prox(seed):
    """argmin ½‖v − z‖² + thr(|v₀| + √2 Σ‖v_pair‖), by scipy.optimize.minimize and a 2-D grid per pair."""
    rng = np.random.default_rng(seed)
    M = 2
    z = rng.standard_normal(2 * M + 1) * 1.5
    thr = 0.4

    def obj(v):
        return 0.5 * np.sum((v - z) ** 2) + thr * (abs(v[0]) + SQRT2 * np.sum(np.hypot(v[1::2], v[2::2])))

    got = pair_threshold(z, thr)
    # Nelder–Mead from two starts; the objective is 1-strongly convex so the minimiser is unique
    best = min((minimize(obj, x0, method="Nelder-Mead",
                         options={"xatol": 1e-11, "fatol": 1e-15, "maxiter": 40000, "maxfev": 40000})
                for x0 in (z, got + 0.1)), key=lambda r: r.fun)
    assert obj(got) <= best.fun + 1e-12
    # strong convexity: ‖v − v*‖² ≤ 2 (obj(v) − obj(v*)); Nelder–Mead gets obj to ~1e-14
    assert np.linalg.norm(best.x - got) < 1e-5
    # brute force, pair by pair (the objective is separable), on a square around 0 and z_pair that
    # contains the minimiser (it lies on the segment from 0 to z_pair); spacing h = 2R/2000
    for m in range(1, M + 1):
        zp = z[2 * m - 1:2 * m + 1]
        R = np.max(np.abs(zp)) + 0.5
        h = 2 * R / 2000
        a, b = np.meshgrid(np.linspace(-R, R, 2001), np.linspace(-R, R, 2001), indexing="ij")
        f = 0.5 * ((a - zp[0]) ** 2 + (b - zp[1]) ** 2) + thr * SQRT2 * np.hypot(a, b)
        gp = got[2 * m - 1:2 * m + 1]
        assert 0.5 * np.sum((gp - zp) ** 2) + thr * SQRT2 * np.hypot(*gp) <= f.min() + 1e-15
        i = np.unravel_index(np.argmin(f), f.shape)
        assert np.hypot(a[i] - gp[0], b[i] - gp[1]) <= h * SQRT2


# -- Lipschitz constant ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(7, 15), (15, 7), (9, 9), (1, 5)])
def test_lipschitz_is_twice_sigma_max_squared(shape):
    Phi = np.random.default_rng(sum(shape)).standard_normal(shape)
    s = np.linalg.svd(Phi, compute_uv=False)
    assert lipschitz(Phi) == pytest.approx(2 * s[0] ** 2, rel=1e-12)


# -- the real ℓ1 problem ---------------------------------------------------------------------------
def lbfgsb_l1(Phi, alpha, mu):
    """min ‖Φ(p − n) − α‖² + μ 1ᵀ(p + n), p, n ≥ 0: a smooth bound-constrained QP."""
    N = Phi.shape[1]
    Q = Phi.T @ Phi
    q = Phi.T @ alpha

    def fg(w):
        th = w[:N] - w[N:]
        r = Phi @ th - alpha
        g = 2 * (Q @ th - q)
        return r @ r + mu * w.sum(), np.concatenate([g + mu, -g + mu])
    res = minimize(fg, np.zeros(2 * N), jac=True, method="L-BFGS-B", bounds=[(0, None)] * (2 * N),
                   options={"ftol": 1e-16, "gtol": 1e-13, "maxiter": 50000, "maxcor": 50})
    return res.x[:N] - res.x[N:], res.fun


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fista_real_matches_lbfgsb(seed):
    Phi, alpha, mu = problem(seed)
    L = lipschitz(Phi)
    theta = fista(Phi, alpha, mu, 20000, L)
    ref, fref = lbfgsb_l1(Phi, alpha, mu)
    f = F_real(Phi, alpha, mu, theta)
    # both near-optimal: FISTA's O(1/k²) bound at k = 2e4 is ~1e-9·L‖θ*‖², and in practice linear here
    assert abs(f - fref) <= 1e-8 * abs(fref)
    assert f <= fref + 1e-10 * abs(fref)  # FISTA is at least as good as the independent solver
    assert objective(Phi, alpha, mu, theta) == pytest.approx(f, rel=1e-13)
    assert 0 < np.count_nonzero(theta) < Phi.shape[1]  # the test problem really is sparse, not trivial


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fista_real_kkt(seed):
    Phi, alpha, mu = problem(seed)
    theta = fista(Phi, alpha, mu, 20000, lipschitz(Phi))
    g = 2 * Phi.T @ (alpha - Phi @ theta)   # −∇f ∈ μ ∂‖θ‖₁
    on = theta != 0
    # on the support: −∇f_i = μ sign θ_i; off it |−∇f_i| ≤ μ.  1e-7 μ: FISTA has converged linearly
    np.testing.assert_allclose(g[on], mu * np.sign(theta[on]), rtol=0, atol=1e-7 * mu)
    assert np.all(np.abs(g[~on]) <= mu * (1 + 1e-7))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fista_group_kkt(seed):
    Phi, alpha, mu = problem(seed, K=9, N=13, frac=0.3)
    theta = fista(Phi, alpha, mu, 20000, lipschitz(Phi), groups="complex")
    g = 2 * Phi.T @ (alpha - Phi @ theta)
    tol = 1e-7 * mu
    groups = [(np.array([0]), 1.0)] + [(np.array([2 * m - 1, 2 * m]), SQRT2) for m in range(1, 7)]
    n_on = 0
    for idx, w in groups:
        v = theta[idx]
        nv = np.linalg.norm(v)
        if nv > 0:   # −∇f_g = μ w v/‖v‖
            n_on += 1
            np.testing.assert_allclose(g[idx], mu * w * v / nv, rtol=0, atol=tol)
        else:        # ‖−∇f_g‖ ≤ μ w
            assert np.linalg.norm(g[idx]) <= mu * w + tol
    assert 0 < n_on < len(groups)
    assert objective(Phi, alpha, mu, theta, groups="complex") == pytest.approx(F_group(Phi, alpha, mu, theta),
                                                                                 rel=1e-13)


def test_objective_decreases_and_warm_start_is_fixed_point():
    for groups, F in (("real", F_real), ("complex", F_group)):
        Phi, alpha, mu = problem(5, K=12, N=21)
        L = lipschitz(Phi)
        assert F(Phi, alpha, mu, fista(Phi, alpha, mu, 10, L, groups=groups)) <= F(Phi, alpha, mu, np.zeros(21))
        star = fista(Phi, alpha, mu, 20000, L, groups=groups)
        start = star.copy()
        again = fista(Phi, alpha, mu, 50, L, theta0=start, groups=groups)
        np.testing.assert_array_equal(start, star)  # θ₀ not modified
        # θ* is a fixed point of p_L and the momentum term vanishes: only rounding moves it
        np.testing.assert_allclose(again, star, rtol=0, atol=1e-12 * np.linalg.norm(star))
        # a larger L (smaller step) is still a valid FISTA step: same minimiser
        slow = fista(Phi, alpha, mu, 20000, 1.5 * L, groups=groups)
        assert F(Phi, alpha, mu, slow) == pytest.approx(F(Phi, alpha, mu, star), rel=1e-9)


# -- the paper's complex ℓ1 problem -------------------------------------------------------------
def complex_fista(Phi_c, alpha, mu, iterations, L):
    """Beck–Teboulle FISTA in C^N on ‖Φθ − α‖² + μ Σ_m |θ_m| (complex soft threshold)."""
    n = Phi_c.shape[1]
    theta = np.zeros(n, dtype=complex)
    y = theta.copy()
    t = 1.0
    thr = mu / L
    for _ in range(iterations):
        z = y - (2.0 / L) * (Phi_c.conj().T @ (Phi_c @ y - alpha))
        mag = np.abs(z)
        with np.errstate(divide="ignore", invalid="ignore"):
            new = np.where(mag > 0, z * np.maximum(0.0, 1.0 - thr / mag), 0.0)
        t_next = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = new + ((t - 1) / t_next) * (new - theta)
        theta, t = new, t_next
    return theta


def F_complex(Phi_c, alpha, mu, theta):
    r = Phi_c @ theta - alpha
    return float(np.vdot(r, r).real + mu * np.sum(np.abs(theta)))


@pytest.fixture(scope="module")
def paper_problem():
    """Φ = UG, α = U(r − Hx) of the paper's plant, M = 6, K = 7, in both bases."""
    T, M, K = 2 * np.pi, 6, 7
    times = sample_times(T, 2 * M + 1, "open")
    mods = {k: PeriodModel(paper_plant(), Dac(Basis(T, M, k), "foh", 96)) for k in ("complex", "real")}
    rng = np.random.default_rng(11)
    idx = np.sort(rng.permutation(2 * M + 1)[:K])
    x = np.array([0.3, -0.8])
    r = np.sin(2 * times) + 0.5 * np.cos(times)
    H = mods["real"].H(times)
    alpha = (r - H @ x)[idx]
    Phi_c = mods["complex"].G(times)[idx]
    Phi_r = mods["real"].G(times)[idx]
    np.testing.assert_allclose(Phi_c[:, ::-1], np.conj(Phi_c), atol=1e-15)  # conjugate-symmetric columns
    mu = 0.2 * np.max(np.abs(2 * Phi_c.conj().T @ alpha))
    return Phi_c, Phi_r, alpha, mu


@pytest.mark.parametrize("iterations", [1, 7, 200, 20000])
def test_group_fista_is_the_complex_l1(paper_problem, iterations):
    Phi_c, Phi_r, alpha, mu = paper_problem
    L = lipschitz(Phi_r)
    # same step in both: σ_max(Φ_c) = σ_max(Φ_r), the coordinate change being unitary
    assert 2 * np.linalg.svd(Phi_c, compute_uv=False)[0] ** 2 == pytest.approx(L, rel=1e-12)
    ref = complex_fista(Phi_c, alpha, mu, iterations, L)
    got = real_to_complex(fista(Phi_r, alpha, mu, iterations, L, groups="complex"))
    # the two iterations are the same map in unitary coordinates: equal up to rounding at every k
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * max(np.linalg.norm(ref), 1e-3))
    np.testing.assert_allclose(ref[::-1], np.conj(ref), atol=1e-12)  # the complex iterate stays real-valued u
    if iterations == 20000:
        assert 0 < np.count_nonzero(np.abs(ref) > 0) < ref.size
        # the complex objective of the real-coordinate solution equals its group objective
        a = fista(Phi_r, alpha, mu, iterations, L, groups="complex")
        assert F_complex(Phi_c, alpha, mu, got) == pytest.approx(F_group(Phi_r, alpha, mu, a), rel=1e-12)
