"""Basis V_M and the sample grid (cosim/model/basis.py), against references computed here.

References: the basis functions written out from the paper's formula (ψ_m = e^{jω_m t}/√T and the
orthonormal cos/sin set), inner products by Gauss–Legendre and by scipy.integrate.quad.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from cosim.model.basis import Basis, complex_to_real, real_to_complex, sample_times

T = 2 * np.pi
CASES = [(2 * np.pi, 4), (1.3, 3), (2 * np.pi, 50)]


def psi_complex(t, period, M):
    """Columns m = −M..M of e^{j 2π m t / T}/√T, written from the paper's formula."""
    m = np.arange(-M, M + 1)
    return np.exp(1j * 2 * np.pi * np.outer(t, m) / period) / np.sqrt(period)


def psi_real(t, period, M):
    """Columns 1/√T, √(2/T)cos ω_1 t, √(2/T)sin ω_1 t, ..., written from the formula."""
    t = np.asarray(t, dtype=float)
    cols = [np.full(t.shape, 1 / np.sqrt(period))]
    for m in range(1, M + 1):
        w = 2 * np.pi * m / period
        cols += [np.sqrt(2 / period) * np.cos(w * t), np.sqrt(2 / period) * np.sin(w * t)]
    return np.stack(cols, axis=-1)


def gauss_legendre(period, n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * period * (x + 1), 0.5 * period * w


def random_symmetric(rng, M):
    """A conjugate-symmetric θ ∈ C^N (θ_{−m} = conj θ_m, θ_0 real)."""
    pos = rng.standard_normal(M + 1) + 1j * rng.standard_normal(M + 1)
    pos[0] = pos[0].real
    return np.concatenate([np.conj(pos[:0:-1]), pos])


@pytest.mark.parametrize("kind", ["complex", "real"])
@pytest.mark.parametrize("period,M", CASES)
def test_evaluate_matches_formula(kind, period, M):
    t = np.linspace(-0.3, 1.7 * period, 57)
    ref = psi_complex(t, period, M) if kind == "complex" else psi_real(t, period, M)
    got = Basis(period, M, kind).evaluate(t)
    # |ψ| ≤ √(2/T); the phases ω_M t are ≤ ~600 rad, so rounding in the argument is ~1e-13
    assert got.shape == (t.size, 2 * M + 1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)


@pytest.mark.parametrize("kind", ["complex", "real"])
@pytest.mark.parametrize("period,M", CASES)
def test_orthonormal_gauss_legendre(kind, period, M):
    # Gauss–Legendre with n nodes is exact for polynomials of degree 2n−1; the integrands are entire
    # with frequency ≤ 2ω_M, so n = 4M + 40 nodes give errors far below 1e-13.
    t, w = gauss_legendre(period, 4 * M + 40)
    P = Basis(period, M, kind).evaluate(t)
    gram = (P * w[:, None]).T @ np.conj(P)
    np.testing.assert_allclose(gram, np.eye(2 * M + 1), rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", ["complex", "real"])
def test_orthonormal_quad(kind):
    """A few entries of the Gram matrix by adaptive quadrature (independent of the node choice)."""
    period, M = 1.7, 3
    b = Basis(period, M, kind)

    def inner(i, j):
        def f(t, part):
            v = b.evaluate(np.array([t]))[0]
            z = v[i] * np.conj(v[j])
            return z.real if part == 0 else z.imag
        re = quad(f, 0, period, args=(0,), epsabs=1e-13, epsrel=1e-13, limit=200)[0]
        im = quad(f, 0, period, args=(1,), epsabs=1e-13, epsrel=1e-13, limit=200)[0]
        return re + 1j * im

    n = 2 * M + 1
    for i in range(n):
        for j in (i, (i + 1) % n, (i + 3) % n, n - 1 - i):
            # quad at epsabs 1e-13 on smooth periodic integrands: error ≪ 1e-10
            assert abs(inner(i, j) - (1.0 if i == j else 0.0)) < 1e-10, (i, j)


@pytest.mark.parametrize("M", [1, 4, 50])
def test_complex_real_round_trip_and_unitarity(M):
    rng = np.random.default_rng(M)
    for _ in range(5):
        theta = random_symmetric(rng, M)
        a = complex_to_real(theta)
        assert a.dtype == float and a.shape == theta.shape
        np.testing.assert_allclose(real_to_complex(a), theta, rtol=0, atol=1e-14)
        # unitary: the Euclidean norm is preserved (a conjugate pair has |θ_m|² + |θ_−m|² = a_m² + b_m²)
        assert np.linalg.norm(a) == pytest.approx(np.linalg.norm(theta), rel=1e-14)
        x = rng.standard_normal(2 * M + 1)
        z = real_to_complex(x)
        np.testing.assert_allclose(complex_to_real(z), x, rtol=0, atol=1e-14)
        assert np.linalg.norm(z) == pytest.approx(np.linalg.norm(x), rel=1e-14)
        # inner products preserved too (polarisation), and the image is conjugate-symmetric
        y = rng.standard_normal(2 * M + 1)
        assert np.vdot(real_to_complex(y), z).real == pytest.approx(y @ x, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(z[::-1], np.conj(z), rtol=0, atol=0)


def test_complex_to_real_formula():
    """a_m = √2 Re θ_m, b_m = −√2 Im θ_m (written out element by element)."""
    M = 3
    theta = random_symmetric(np.random.default_rng(7), M)
    a = complex_to_real(theta)
    assert a[0] == theta[M].real
    for m in range(1, M + 1):
        assert a[2 * m - 1] == pytest.approx(np.sqrt(2) * theta[M + m].real, rel=1e-15)
        assert a[2 * m] == pytest.approx(-np.sqrt(2) * theta[M + m].imag, rel=1e-15)


@pytest.mark.parametrize("period,M", CASES)
def test_synthesize_same_signal_in_both_bases(period, M):
    rng = np.random.default_rng(3)
    theta = random_symmetric(rng, M)
    t = np.linspace(0, period, 301)
    ref = (psi_complex(t, period, M) @ theta)
    assert np.max(np.abs(ref.imag)) < 1e-12  # the test's own θ really is a real signal
    u_c = Basis(period, M, "complex").synthesize(theta, t)
    u_r = Basis(period, M, "real").synthesize(complex_to_real(theta), t)
    assert np.isrealobj(u_c) and np.isrealobj(u_r)
    scale = np.sum(np.abs(theta)) / np.sqrt(period)  # bound on |u|; rounding is ~1e-13 of it
    np.testing.assert_allclose(u_c, ref.real, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(u_r, ref.real, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("period,N", [(2 * np.pi, 101), (1.0, 7), (3.3, 3)])
def test_grids(period, N):
    closed = sample_times(period, N, "closed")
    opened = sample_times(period, N, "open")
    assert closed.shape == opened.shape == (N,)
    assert closed[0] == 0.0 and opened[0] == 0.0
    # closed: t_n = (n−1)T/(N−1) — ends exactly at T; open: (n−1)T/N — ends at T − T/N
    assert closed[-1] == pytest.approx(period, rel=1e-15)
    assert opened[-1] == pytest.approx(period - period / N, rel=1e-15)
    np.testing.assert_allclose(np.diff(closed), period / (N - 1), rtol=1e-12)
    np.testing.assert_allclose(np.diff(opened), period / N, rtol=1e-12)
    assert np.all(opened < period)
    with pytest.raises(ValueError, match="grid"):
        sample_times(period, N, "half-open")


def test_omegas_and_n_coeffs():
    b = Basis(2.5, 6)
    assert b.n_coeffs == 13
    np.testing.assert_allclose(b.omegas, 2 * np.pi * np.arange(7) / 2.5, rtol=1e-15)
