"""The native FISTA kernel (cosim.control.native) against the numpy reference (cosim.control.fista.fista)."""
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from cosim.control import native
from cosim.control.fista import fista, lipschitz

if not native.available():
    pytest.skip(f"native FISTA kernel unavailable: {native.unavailable_reason()}", allow_module_level=True)

from cosim.control.native import fista_native  # noqa: E402

RTOL = 1e-12
REPO = Path(__file__).resolve().parents[2]


def problem(K, N, seed=0, mu=0.5, margin=1.0):
    rng = np.random.default_rng(seed)
    Phi = rng.standard_normal((K, N))
    alpha = rng.standard_normal(K)
    return Phi, alpha, mu, margin * lipschitz(Phi)


def warm_start(Phi, alpha, mu, L, groups, seed=1):
    """θ₀ as in a controller period: the previous period's θ for slightly different data."""
    noise = 0.1 * np.random.default_rng(seed).standard_normal(alpha.shape)
    return fista(Phi, alpha + noise, mu, 10, L, groups=groups)


def rel_err(x, ref):
    scale = np.abs(ref).max()
    return np.abs(x - ref).max() / scale if scale else np.abs(x).max()


SHAPES = [(33, 101), (1, 1), (1, 7), (5, 9), (20, 21), (101, 33)]


# complex groups need odd N = 2M + 1; the even shapes run with real groups only
CASES = [(K, N, g) for K, N in SHAPES for g in ("real", "complex")] + [(8, 12, "real"), (3, 2, "real")]


@pytest.mark.parametrize("K,N,groups", CASES)
@pytest.mark.parametrize("start", ["cold", "warm"])
@pytest.mark.parametrize("iterations", [0, 1, 10])
def test_matches_reference(K, N, groups, start, iterations):
    for seed in range(3):
        Phi, alpha, mu, L = problem(K, N, seed, mu=0.3 + seed, margin=1.0 + 0.5 * seed)
        theta0 = warm_start(Phi, alpha, mu, L, groups) if start == "warm" else None
        ref = fista(Phi, alpha, mu, iterations, L, theta0, groups)
        assert rel_err(fista_native(Phi, alpha, mu, iterations, L, theta0, groups), ref) <= RTOL


@pytest.mark.parametrize("groups", ["real", "complex"])
@pytest.mark.parametrize("K,N", SHAPES)
def test_matches_reference_200_iterations_cold(K, N, groups):
    for seed in range(5):
        Phi, alpha, mu, L = problem(K, N, seed)
        ref = fista(Phi, alpha, mu, 200, L, groups=groups)
        assert rel_err(fista_native(Phi, alpha, mu, 200, L, groups=groups), ref) <= RTOL


@pytest.mark.parametrize("groups", ["real", "complex"])
def test_200_iterations_warm_tall_phi(groups):
    # K > N: f is strongly convex, the iteration contracts and rounding differences die out.
    Phi, alpha, mu, L = problem(101, 33)
    theta0 = warm_start(Phi, alpha, mu, L, groups)
    ref = fista(Phi, alpha, mu, 200, L, theta0, groups)
    assert rel_err(fista_native(Phi, alpha, mu, 200, L, theta0, groups), ref) <= RTOL


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="long double is not extended precision here")
@pytest.mark.parametrize("groups", ["real", "complex"])
def test_200_iterations_far_warm_start_as_accurate_as_numpy(groups):
    """Wide Φ from a far-off θ₀: 200 FISTA steps amplify rounding (momentum in the null space of Φ), so
    numpy and native agree only to ~1e-9 here.  Judge both against a long-double run instead."""
    Phi, alpha, mu, L = problem(33, 101, seed=3)
    theta0 = 3.0 * np.random.default_rng(7).standard_normal(101)
    exact = long_double_fista(Phi, alpha, mu, 200, L, theta0, groups)
    err_numpy = rel_err(fista(Phi, alpha, mu, 200, L, theta0, groups), exact)
    err_native = rel_err(fista_native(Phi, alpha, mu, 200, L, theta0, groups), exact)
    assert err_native <= 10 * err_numpy + RTOL


def long_double_fista(Phi, alpha, mu, iterations, L, theta0, groups):
    """Beck & Teboulle FISTA in extended precision, written independently of both implementations."""
    ld = np.longdouble
    Phi, alpha, L, mu = Phi.astype(ld), alpha.astype(ld), ld(L), ld(mu)
    thr = mu / L
    theta = theta0.astype(ld)
    y, t = theta.copy(), ld(1)
    for _ in range(iterations):
        z = y - (2 / L) * (Phi.T @ (Phi @ y - alpha))
        new = z - np.clip(z, -thr, thr)
        if groups == "complex":
            a, b = z[1::2], z[2::2]
            norm = np.sqrt(a * a + b * b)
            scale = np.maximum(1 - np.sqrt(ld(2)) * thr / np.where(norm > 0, norm, 1), 0) * (norm > 0)
            new[1::2], new[2::2] = a * scale, b * scale
        t_next = (1 + np.sqrt(1 + 4 * t * t)) / 2
        y = new + (t - 1) / t_next * (new - theta)
        theta, t = new, t_next
    return theta


def test_large_mu_gives_exact_zeros():
    Phi, alpha, _, L = problem(33, 101)
    for groups in ("real", "complex"):
        assert not fista_native(Phi, alpha, 1e6, 10, L, groups=groups).any()


def test_zero_iterations_returns_a_copy_of_theta0():
    Phi, alpha, mu, L = problem(5, 9)
    theta0 = np.arange(9.0)
    out = fista_native(Phi, alpha, mu, 0, L, theta0)
    np.testing.assert_array_equal(out, theta0)
    out[0] = 42.0
    assert theta0[0] == 0.0


def test_inputs_untouched_and_results_independent():
    Phi, alpha, mu, L = problem(33, 101)
    theta0 = warm_start(Phi, alpha, mu, L, "real")
    copies = Phi.copy(), alpha.copy(), theta0.copy()
    first = fista_native(Phi, alpha, mu, 10, L, theta0)
    kept = first.copy()
    fista_native(Phi, alpha, mu, 3, L)  # reuses the scratch buffer
    np.testing.assert_array_equal(first, kept)
    for a, b in zip((Phi, alpha, theta0), copies):
        np.testing.assert_array_equal(a, b)


def frozen(a):
    a = np.array(a)
    a.flags.writeable = False
    return a


def test_non_contiguous_float32_readonly_and_list_inputs():
    Phi, alpha, mu, L = problem(33, 202)
    Phi = Phi[:, ::2]  # non-contiguous view
    theta0 = np.linspace(-1, 1, 202)[::2]
    ref = fista(np.ascontiguousarray(Phi), alpha, mu, 10, L, theta0.copy())
    variants = [
        (Phi, alpha, theta0),
        (np.asfortranarray(Phi), list(alpha), list(theta0)),
        (frozen(Phi), frozen(alpha), frozen(theta0)),
    ]
    for P, a, th in variants:
        assert rel_err(fista_native(P, a, mu, 10, L, th), ref) <= RTOL
    P32, a32 = Phi.astype(np.float32), alpha.astype(np.float32)
    ref32 = fista(P32.astype(float), a32.astype(float), mu, 10, L)
    assert rel_err(fista_native(P32, a32, np.float32(mu), np.int64(10), L), ref32) <= RTOL


def test_concurrent_calls_from_threads():
    # ctypes drops the GIL during the call; each thread must get its own scratch buffer.
    Phi, alpha, mu, L = problem(33, 101)
    ref = fista_native(Phi, alpha, mu, 50, L, groups="complex")
    bad = []

    def worker():
        for _ in range(200):
            if not np.array_equal(fista_native(Phi, alpha, mu, 50, L, groups="complex"), ref):
                bad.append(1)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not bad


GOOD = dict(Phi=np.ones((3, 5)), alpha=np.ones(3), mu=0.1, iterations=5, L=100.0)


@pytest.mark.parametrize("change,match", [
    (dict(Phi=np.ones((0, 5)), alpha=np.ones(0)), r"K >= 1"),
    (dict(Phi=np.ones((3, 0))), r"N >= 1"),
    (dict(L=0.0), r"L must be finite and > 0, got 0.0"),
    (dict(L=-1.0), r"L must be"),
    (dict(L=float("nan")), r"L must be"),
    (dict(L=float("inf")), r"L must be"),
    (dict(mu=-0.1), r"mu must be finite and >= 0, got -0.1"),
    (dict(mu=float("nan")), r"mu must be"),
    (dict(iterations=-1), r"iterations must be >= 0, got -1"),
    (dict(groups="imag"), r"groups must be 'real' or 'complex', got 'imag'"),
    (dict(Phi=np.ones((3, 4)), groups="complex"), r"odd number of coefficients.*N=4"),
    (dict(Phi=np.ones(5)), r"K×N matrix"),
    (dict(alpha=np.ones(4)), r"alpha must have shape \(3,\)"),
    (dict(theta0=np.ones(4)), r"theta0 must have shape \(5,\)"),
    (dict(iterations=2**31), r"must fit a C int"),
])
def test_bad_arguments_raise_value_error(change, match):
    with pytest.raises(ValueError, match=match):
        fista_native(**{**GOOD, **change})


def test_kernel_returns_negative_codes():
    kernel = native._load()
    Phi, alpha, out, work = np.ones((3, 5)), np.ones(3), np.empty(5), np.empty(native.work_size(3, 5))
    args = [Phi.ctypes.data, 3, 5, alpha.ctypes.data, 0.1, 100.0, 5, None, 0, out.ctypes.data, work.ctypes.data]
    assert kernel(*args) == 0
    assert kernel(*args[:-1], None) == -1
    assert kernel(*args[:8], 1, *args[9:]) == 0
    assert kernel(*args[:2], 4, *args[3:8], 1, *args[9:]) == -8


def test_missing_compiler_is_reported_not_raised_at_import():
    code = ("import cosim.control.native as n; assert not n.available(); print(n.unavailable_reason())\n"
            "try:\n    n.fista_native([[1.0]], [1.0], 0.1, 1, 4.0)\n"
            "except RuntimeError as e:\n    print(e)\n")
    env = {**os.environ, "CC": "/nonexistent/cc", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "/nonexistent/cc" in proc.stdout and "gcc" in proc.stdout


@pytest.mark.parametrize("groups", ["real", "complex"])
@pytest.mark.parametrize("bad", [np.inf, np.nan])
def test_non_finite_phi_is_not_skipped_over(groups, bad):
    """The kernel skips the columns of Φ where y_j = 0 (a·0 adds nothing) only for finite Φ: with an inf
    or NaN in such a column the product is NaN, as numpy computes it, not a skipped term."""
    Phi, alpha, mu, L = problem(5, 9)
    Phi[1, 4] = bad
    theta0 = np.zeros(9)
    theta0[2] = 1.0                        # y_4 = 0 in the first iteration
    with np.errstate(invalid="ignore", over="ignore"):
        ref = fista(Phi, alpha, mu, 1, L, theta0, groups)
    assert np.isnan(ref).all()
    np.testing.assert_array_equal(fista_native(Phi, alpha, mu, 1, L, theta0, groups), ref)


@pytest.mark.parametrize("groups", ["real", "complex"])
def test_sparse_iterates_as_in_a_controller_period(groups):
    """θ₀ and the iterates mostly zero (the skipped columns, the pairs thresholded without hypot)."""
    rng = np.random.default_rng(4)
    Phi, alpha = rng.standard_normal((33, 101)), rng.standard_normal(33)
    L = lipschitz(Phi)
    theta0 = np.zeros(101)
    theta0[[0, 7, 8, 40]] = [0.5, -1.0, 2.0, 0.25]
    for mu in (8.0, 12.0, 18.0):
        ref = fista(Phi, alpha, mu, 10, L, theta0, groups)
        assert 0 < np.count_nonzero(ref) < 40
        assert rel_err(fista_native(Phi, alpha, mu, 10, L, theta0, groups), ref) <= RTOL


@pytest.mark.parametrize("blocks, n", [(2, 11), (4, 101)])
def test_blocks_of_complex_groups_match_numpy(blocks, n):
    """A plan's H vectors end to end, each with its own θ₀ and pairs (cosim.control.ppc): the kernel's blocks
    against numpy's ``fista(..., blocks=H)`` to rounding."""
    from cosim.control.fista import fista, lipschitz
    from cosim.control.native import fista_native
    rng = np.random.default_rng(blocks)
    N = blocks * n
    Phi, alpha = rng.normal(size=(30 * blocks, N)), rng.normal(size=30 * blocks)
    L, x0 = lipschitz(Phi), rng.normal(size=N)
    want = fista(Phi, alpha, 0.4, 25, L, x0, groups="complex", blocks=blocks)
    got = fista_native(Phi, alpha, 0.4, 25, L, x0, groups="complex", blocks=blocks)
    assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.abs(want).max())
    with pytest.raises(ValueError, match="blocks"):
        fista_native(Phi, alpha, 0.4, 5, L, groups="complex", blocks=blocks + 1)   # N not a multiple
