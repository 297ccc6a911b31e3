"""Exact period maps of plant + DAC (cosim/model/lti.py) against quadrature and ODE-solver references.

G, H: y(t) = ∫₀ᵗ cᵀ e^{A(t−s)} b u(s) ds + d u(t) evaluated by scipy.integrate.quad (real and
imaginary parts separately), with u(s) the basis function itself (ideal DAC) or its zero-/first-order
hold written out in this file.  A_T, Γ_T: scipy.integrate.solve_ivp at rtol 1e-12.

The impulse response h(τ) = cᵀ e^{Aτ} b used inside quad comes from an eigendecomposition of A
(checked against scipy.linalg.expm), a route the code under test does not use.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from cosim.model.basis import Basis, sample_times
from cosim.model.dac import Dac
from cosim.model.lti import PeriodModel, StateSpace, paper_plant

T = 2 * np.pi
M = 2                 # N = 5: small enough for hundreds of quad calls
L = 8                 # hold DAC: coarse, so a hold differs visibly from the ideal input
# closed grid t_n = nT/4 falls on knots (nT/8), the open grid nT/5 mostly does not

PLANTS = {
    "paper": paper_plant(),
    # (s+1)(s+2)(s+3) in companion form, with feedthrough
    "third-order-d": StateSpace(A=[[0, 1, 0], [0, 0, 1], [-6, -11, -6]], b=[0, 0, 1], c=[2, -1, 0.5], d=0.25),
    # eigenvalue 0 = jω_0: the m = 0 harmonic is resonant (augmented-exponential fallback)
    "integrator": StateSpace(A=[[0, 1], [0, -2]], b=[0, 1], c=[1, 0.5], d=0.1),
    # eigenvalues ±j = ±jω_1 for T = 2π: the m = 1 harmonic is resonant
    "oscillator": StateSpace(A=[[0, 1], [-1, 0]], b=[0, 1], c=[1, 0.3]),
}


# -- independent references ---------------------------------------------------------------------
def impulse_response(plant: StateSpace):
    """h(τ) = cᵀ e^{Aτ} b = Σ_i r_i e^{λ_i τ} from the eigendecomposition of A."""
    lam, V = np.linalg.eig(plant.A)
    r = (plant.c @ V) * np.linalg.solve(V, plant.b)
    for tau in (0.0, 0.37, 2.9, T):  # the eigen route must agree with expm (A here is diagonalisable)
        assert abs((r * np.exp(lam * tau)).sum() - plant.c @ expm(plant.A * tau) @ plant.b) < 1e-12

    def h(tau: float) -> float:
        return float(np.real((r * np.exp(lam * tau)).sum()))
    return h


def basis_functions(kind: str, period: float, harmonics: int):
    """The N basis functions as scalar callables, from the formulas (position j)."""
    if kind == "complex":
        return [lambda s, m=m: np.exp(1j * 2 * np.pi * m * s / period) / math.sqrt(period)
                for m in range(-harmonics, harmonics + 1)]
    fs = [lambda s: 1 / math.sqrt(period)]
    for m in range(1, harmonics + 1):
        w = 2 * np.pi * m / period
        fs += [lambda s, w=w: math.sqrt(2 / period) * math.cos(w * s),
               lambda s, w=w: math.sqrt(2 / period) * math.sin(w * s)]
    return fs


def held(f, kind: str, period: float, steps: int):
    """u(s) fed by a ZOH/FOH DAC with τ = T/L: f(iτ) held, or linear from f(iτ) to f((i+1)τ).

    At a knot iτ, i ≥ 1, the value is the left limit (the end of the segment it closes), as
    documented in Dac.segment_of; s = 0 starts the first segment.
    """
    tau = period / steps
    if kind == "ideal":
        return f

    def u(s: float):
        i = min(max(int(math.ceil(s / tau - 1e-9)) - 1, 0), steps - 1)
        if kind == "zoh":
            return f(i * tau)
        return f(i * tau) + (f((i + 1) * tau) - f(i * tau)) * (s - i * tau) / tau
    return u


def reference_G(plant, kind, dac_kind, times, period=T, harmonics=M, steps=L):
    h = impulse_response(plant)
    tau = period / steps
    out = np.zeros((len(times), 2 * harmonics + 1), dtype=complex if kind == "complex" else float)
    for j, f in enumerate(basis_functions(kind, period, harmonics)):
        u = held(f, dac_kind, period, steps)
        for row, t in enumerate(times):
            # breakpoints at the knots (hold kinks) so quad never straddles a discontinuity
            pts = [p for p in np.arange(1, steps) * tau if 0 < p < t] if dac_kind != "ideal" else None
            val = 0j
            for part in ((np.real, 1.0), (np.imag, 1j)) if kind == "complex" else ((np.real, 1.0),):
                g, unit = part
                integral = quad(lambda s: h(t - s) * g(u(s)), 0.0, t, points=pts, limit=400,
                                epsabs=1e-13, epsrel=1e-13)[0] if t > 0 else 0.0
                val += unit * (integral + plant.d * g(u(t)))
            out[row, j] = val if kind == "complex" else val.real
    return out


def ode_end_state(plant, kind, dac_kind, period=T, harmonics=M, steps=L):
    """Γ_T: x(T) from x(0) = 0 for each basis function, by solve_ivp (segment by segment for holds)."""
    n = plant.n_states
    fs = basis_functions(kind, period, harmonics)
    dtype = complex if kind == "complex" else float
    x = np.zeros(n * len(fs), dtype=dtype)
    bounds = [(0.0, period)] if dac_kind == "ideal" else \
        [(i * period / steps, (i + 1) * period / steps) for i in range(steps)]
    us = [held(f, dac_kind, period, steps) for f in fs]
    for a, b in bounds:
        mid = 0.5 * (a + b)  # which segment: evaluate the hold inside it, never at the kink

        def rhs(t, z):
            X = z.reshape(len(fs), n)
            if dac_kind == "ideal":
                u = np.array([f(t) for f in fs])
            elif dac_kind == "zoh":
                u = np.array([uh(mid) for uh in us])
            else:  # FOH: linear on [a, b], through the segment's end values
                ua = np.array([f(a) for f in fs])
                ub = np.array([f(b) for f in fs])
                u = ua + (ub - ua) * (t - a) / (b - a)
            return (X @ plant.A.T + np.outer(u, plant.b)).reshape(-1)
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-12, atol=1e-14)
        assert sol.success
        x = sol.y[:, -1]
    return x.reshape(len(fs), n).T


def model(plant, kind, dac_kind, period=T, harmonics=M, steps=L):
    return PeriodModel(plant, Dac(Basis(period, harmonics, kind), dac_kind, steps))


TIMES = np.unique(np.concatenate([sample_times(T, 2 * M + 1, "closed"), sample_times(T, 2 * M + 1, "open"),
                                  [0.123, 4.05]]))


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# -- G and H --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
@pytest.mark.parametrize("kind", ["complex", "real"])
@pytest.mark.parametrize("name", list(PLANTS))
def test_G_against_convolution_quadrature(name, kind, dac_kind):
    plant = PLANTS[name]
    got = model(plant, kind, dac_kind).G(TIMES)
    ref = reference_G(plant, kind, dac_kind, TIMES)
    assert got.shape == ref.shape
    # quad at epsabs/epsrel 1e-13 on smooth pieces: reference error ≲ 1e-12 |G|; the closed forms
    # are exact up to rounding in expm/solve (~1e-14).  1e-8 leaves room for neither to matter.
    assert rel(got, ref) < 1e-8


def test_hold_and_ideal_differ():
    """Sanity of the references above: at L = 8 the three DACs give clearly different G."""
    plant = PLANTS["paper"]
    g = {k: model(plant, "real", k).G(TIMES) for k in ("ideal", "zoh", "foh")}
    assert rel(g["zoh"], g["ideal"]) > 1e-2 and rel(g["foh"], g["ideal"]) > 1e-3


def test_G_complex_columns_conjugate_symmetric_and_real_response():
    """For a real plant the response to ψ_{−m} is the conjugate of that to ψ_m, so G θ is real
    for conjugate-symmetric θ (and equals the real-basis G applied to the real coordinates)."""
    from cosim.model.basis import complex_to_real
    plant = PLANTS["third-order-d"]
    for dac_kind in ("ideal", "foh"):
        Gc = model(plant, "complex", dac_kind).G(TIMES)
        Gr = model(plant, "real", dac_kind).G(TIMES)
        np.testing.assert_allclose(Gc[:, ::-1], np.conj(Gc), rtol=0, atol=1e-14)
        rng = np.random.default_rng(0)
        pos = rng.standard_normal(M + 1) + 1j * rng.standard_normal(M + 1)
        pos[0] = pos[0].real
        theta = np.concatenate([np.conj(pos[:0:-1]), pos])
        y = Gc @ theta
        assert np.max(np.abs(y.imag)) < 1e-13
        np.testing.assert_allclose(y.real, Gr @ complex_to_real(theta), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("name", list(PLANTS))
def test_H_against_solve_ivp(name):
    plant = PLANTS[name]
    n = plant.n_states
    sol = solve_ivp(lambda t, z: (plant.A @ z.reshape(n, n)).reshape(-1), (0, TIMES[-1]), np.eye(n).reshape(-1),
                    method="DOP853", t_eval=TIMES, rtol=1e-12, atol=1e-14)
    ref = np.array([plant.c @ sol.y[:, i].reshape(n, n) for i in range(len(TIMES))])
    got = model(plant, "real", "ideal").H(TIMES)
    # solve_ivp at rtol 1e-12 over ≤ 2π: global error ≲ 1e-10 relative
    assert rel(got, ref) < 1e-8


# -- A_T and Γ_T ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(PLANTS))
def test_A_T_against_solve_ivp(name):
    plant = PLANTS[name]
    n = plant.n_states
    # e^{AT} of the paper plant is ~1e-13 (poles −5, −10 over 2π): a pure relative error control
    # (atol ≈ 0) is needed for the reference to carry digits there
    sol = solve_ivp(lambda t, z: (plant.A @ z.reshape(n, n)).reshape(-1), (0, T), np.eye(n).reshape(-1),
                    method="DOP853", rtol=1e-12, atol=1e-30)
    ref = sol.y[:, -1].reshape(n, n)
    assert rel(model(plant, "real", "foh").A_T, ref) < 1e-8


@pytest.mark.parametrize("dac_kind", ["ideal", "zoh", "foh"])
@pytest.mark.parametrize("kind", ["complex", "real"])
@pytest.mark.parametrize("name", list(PLANTS))
def test_Gamma_T_against_solve_ivp(name, kind, dac_kind):
    plant = PLANTS[name]
    got = model(plant, kind, dac_kind).Gamma_T
    ref = ode_end_state(plant, kind, dac_kind)
    assert got.shape == (plant.n_states, 2 * M + 1)
    # solve_ivp at rtol 1e-12 / atol 1e-14: ≲ 1e-10 relative; 1e-8 as for G
    assert rel(got, ref) < 1e-8


@pytest.mark.parametrize("dac_kind", ["ideal", "foh"])
def test_G_at_T_consistent_with_Gamma_T(dac_kind):
    """y(T⁻) = cᵀ Γ_T + d u(T⁻): the two maps describe the same trajectory."""
    plant = PLANTS["third-order-d"]
    m = model(plant, "real", dac_kind)
    u_T = Basis(T, M, "real").evaluate(np.array([0.0]))[0]  # ideal and FOH: u(T⁻) = u(0) (periodic)
    np.testing.assert_allclose(m.G(np.array([T]))[0], plant.c @ m.Gamma_T + plant.d * u_T, rtol=0, atol=1e-12)


def test_paper_plant_default_resolution():
    """The paper's setting (M = 50, L = 800, FOH): G on the open grid against quad for a few columns."""
    plant = PLANTS["paper"]
    Mp, Lp = 50, 800
    times = sample_times(T, 2 * Mp + 1, "open")[[1, 37, 100]]
    got = model(plant, "real", "ideal", harmonics=Mp, steps=Lp).G(times)
    h = impulse_response(plant)
    cols = [0, 20, 99, 100]  # 1/√T, cos 10t, cos 50t, sin 50t
    fs = basis_functions("real", T, Mp)
    for r, t in enumerate(times):
        for j in cols:
            ref = quad(lambda s: h(t - s) * fs[j](s), 0, t, limit=1000, epsabs=1e-13, epsrel=1e-13)[0]
            # |G| ~ 0.1 here; quad of ≤ 50 oscillations with limit 1000 is good to ~1e-12
            assert abs(got[r, j] - ref) < 1e-8 * np.max(np.abs(got)), (t, j)


NEAR_RESONANT = {
    # ±j√(1+ε) at relative distance ≈ ε/2 from jω_1 (T = 2π): far inside, near and just outside the
    # distance at which the closed form (e^{jωt}I − e^{At})(jωI − A)⁻¹b, which cancels ~log10(2/ε)
    # digits, must give way to the augmented exponential
    "detuned-oscillator-1e-7": StateSpace(A=[[0, 1], [-(1 + 1e-7), 0]], b=[0, 1], c=[1, 0.3]),
    "detuned-oscillator-1e-4": StateSpace(A=[[0, 1], [-(1 + 1e-4), 0]], b=[0, 1], c=[1, 0.3]),
    "detuned-oscillator-4e-4": StateSpace(A=[[0, 1], [-(1 + 4e-4), 0]], b=[0, 1], c=[1, 0.3]),
    "detuned-oscillator-1e-2": StateSpace(A=[[0, 1], [-(1 + 1e-2), 0]], b=[0, 1], c=[1, 0.3]),
    # one state, eigenvalue −1e-10 next to jω_0 = 0 (a 1×1 jωI − A is perfectly conditioned, so a
    # condition-number test cannot see this resonance)
    "leaky-integrator": StateSpace(A=[[-1e-10]], b=[1.0], c=[1.0]),
    # a slow pole next to ω_0 in a 2-state plant: cond(A) ≈ 4e9
    "slow-pole": StateSpace(A=[[0, 1], [-1e-9, -2]], b=[0, 1], c=[1, 0.5]),
}


@pytest.mark.parametrize("name", list(NEAR_RESONANT))
def test_G_and_Gamma_T_near_resonance(name):
    """Regression: the resonance test in PeriodModel._resolvent_b used cond(jωI − A) < 1e10, which let
    near-resonant harmonics take the cancelling closed form (errors ~1e-7 for the 1e-7 oscillator and
    the leaky integrator)."""
    plant = NEAR_RESONANT[name]
    m = model(plant, "complex", "ideal")
    # same references and tolerance as the tests above
    assert rel(m.G(TIMES), reference_G(plant, "complex", "ideal", TIMES)) < 1e-8
    assert rel(m.Gamma_T, ode_end_state(plant, "complex", "ideal")) < 1e-8


def test_shared_model_is_one_per_plant_and_dac_and_its_maps_are_read_only():
    basis = Basis(2 * np.pi, 5, "real")
    dac = Dac(basis, "foh", 40)
    a = PeriodModel.shared(paper_plant(), dac)
    assert PeriodModel.shared(paper_plant(), Dac(Basis(2 * np.pi, 5, "real"), "foh", 40)) is a   # equal, not same
    assert PeriodModel.shared(paper_plant(5.0, 11.0), dac) is not a
    assert PeriodModel.shared(paper_plant(), Dac(basis, "zoh", 40)) is not a
    times = np.linspace(0, 2 * np.pi, 7)
    G = a.G(times)
    assert a.G(times) is G and not G.flags.writeable              # computed once, shared read-only
    np.testing.assert_array_equal(G, PeriodModel(paper_plant(), dac).G(times))
    with pytest.raises(ValueError):
        G[0, 0] = 1.0
