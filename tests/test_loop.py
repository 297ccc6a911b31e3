"""The closed loop (cosim/loop.py) end to end: FMU paths against the exact path, the divergent L2
run, the Simpson period error against a finer grid, and the L2 stability map (cosim/studies/stability/l2.py)
against a brute-force scan and against simulation.

FMU runs use the project's own plant FMU (built on demand by cosim.plant.build, cached in build/).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.linalg import expm

from cosim.model.basis import Basis, complex_to_real, real_coordinates, sample_times
from cosim.config import resolve
from cosim.model.dac import Dac
from cosim.assemble import reference_function
from cosim.loop import run
from cosim.model.lti import PeriodModel, StateSpace
from cosim.studies.stability.l2 import L2LoopMap, critical_mu2


def cfg_of(**overrides):
    return resolve("paper", overrides=overrides)


# θ̂ = θ (no float32 quantisation by the codec): for tests that compare with the linear maps
IDEAL = {"channel.enabled": False}


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def exact_default():
    return run(cfg_of(**{"plant.model": "exact"}), keep="traces")


# -- FMU paths against the exact path -----------------------------------------------------------
# The built-in Co-Simulation FMU advances each communication step with the same closed form as the
# exact path (x ← e^{Aτ}x + Γ0 u + Γ1 u̇ from one augmented exponential), so the two paths differ by
# rounding only (≈1e-15 per step, ~1e-12 after 101·800 steps in a stable loop).  1e-8 relative leaves
# ample room for that and would still catch a wrong step, a missing input derivative (FOH → ZOH changes
# the state by ~1e-3) or an off-by-one in the communication times.  The default preset sends θ through
# the float32 codec, which both paths share: it maps the two (rounding-close) θ to the same θ̂.
FMU_RTOL = 1e-8


def test_fmu_cs_fmi2_foh_matches_exact(exact_default):
    fmu = run(cfg_of(**{"plant.model": "fmu"}), keep="traces")
    ex = exact_default
    assert fmu.verdict == ex.verdict == "ok" and fmu.periods == ex.periods == 101
    assert rel(fmu.x_final, ex.x_final) < FMU_RTOL
    assert fmu.rms == pytest.approx(ex.rms, rel=FMU_RTOL)
    np.testing.assert_allclose(fmu.error_sq, ex.error_sq, rtol=FMU_RTOL, atol=0)
    assert fmu.nonzeros == ex.nonzeros
    for k in (0, 50, 100):
        assert rel(fmu.theta[k], ex.theta[k]) < FMU_RTOL
        assert rel(fmu.traces[k].y, ex.traces[k].y) < FMU_RTOL


def test_fmu_cs_fmi3_zoh_matches_exact():
    ov = {"dac.kind": "zoh", "plant.fmi_version": "3.0", **IDEAL}
    fmu = run(cfg_of(**{"plant.model": "fmu", **ov}))
    ex = run(cfg_of(**{"plant.model": "exact", **ov}))
    assert fmu.verdict == ex.verdict == "ok" and fmu.periods == 101
    assert rel(fmu.x_final, ex.x_final) < FMU_RTOL
    assert fmu.rms == pytest.approx(ex.rms, rel=FMU_RTOL)
    np.testing.assert_allclose(fmu.error_sq, ex.error_sq, rtol=FMU_RTOL, atol=0)
    # and ZOH really is a different input from FOH (the comparison above is not vacuous)
    foh = run(cfg_of(**{"plant.model": "exact", **IDEAL}))
    assert rel(ex.x_final, foh.x_final) > 1e-4


def test_fmu_model_exchange_matches_exact():
    periods, L = 2, 100
    ov = {"sim.periods": periods, "sim.steps_per_period": L, **IDEAL}
    cfg = cfg_of(**{"plant.model": "fmu", "plant.interface": "me", **ov})
    me = run(cfg, keep="traces")
    ex = run(cfg_of(**{"plant.model": "exact", **ov}), keep="traces")
    assert me.verdict == ex.verdict == "ok" and me.periods == periods
    # CVODE keeps each step's local error near rtol·|x| + atol and restarts at every knot, so it takes
    # ≥ periods·L steps; the plant is stable, so local errors add up at most: ≲ periods·L·rtol
    # relative, with a factor 10 because the embedded error estimate is not a strict bound.
    tol = 10 * periods * L * cfg["plant.rtol"] + cfg["plant.atol"]
    assert tol < 1e-6   # the default tolerances make this a sharp test (2e-7)
    assert rel(me.x_final, ex.x_final) < tol
    assert me.rms == pytest.approx(ex.rms, rel=tol)
    for k in range(periods):
        assert np.max(np.abs(me.traces[k].y - ex.traces[k].y)) < tol * np.max(np.abs(ex.traces[k].y))


# -- a divergent L2 run --------------------------------------------------------------------------
@pytest.mark.parametrize("channel", [True, False])
def test_l2_small_mu2_diverges_cleanly(channel):
    cfg = cfg_of(**{"plant.model": "exact", "control.method": "l2", "control.mu2": 1e-5,
                    "channel.enabled": channel})
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # any RuntimeWarning (overflow, invalid) fails the test
        res = run(cfg, keep="traces")
        summary = res.summary()
        rms_value, db = res.rms, res.error_db
    assert res.verdict == "unstable"
    assert "diverged" in res.message and "sim.divergence_bound" in res.message
    assert 0 < res.periods < cfg["sim.periods"]
    for name in ("error_sq", "nonzeros", "groups"):
        assert len(getattr(res, name)) == res.periods, name
        assert np.all(np.isfinite(getattr(res, name))), name
    for name in ("theta", "theta_hat", "x"):
        arr = np.array(getattr(res, name))
        assert arr.shape[0] == res.periods and np.all(np.isfinite(arr)), name
    for tr in res.traces:
        assert np.all(np.isfinite(tr.y)) and np.all(np.isfinite(tr.u))
    assert np.all(np.isfinite(res.x_final)) and np.linalg.norm(res.x_final) <= cfg["sim.divergence_bound"]
    assert math.isfinite(rms_value) and np.all(np.isfinite(db))
    assert summary["verdict"] == "unstable" and summary["periods_completed"] == res.periods
    if channel:
        return   # the float32 codec perturbs θ̂; the count below is for θ̂ = θ

    # independent count of the completed periods: iterate x[k+1] = F x[k] + Γ_T K₂ r[k] (maps built
    # here) until ‖x‖ exceeds the bound; the run stops in the same period
    G, H, A_T, Gam, times = maps_of(cfg)
    K2H, K2 = l2_gain(G, 1e-5, H)
    r = reference_function(cfg)
    x = np.array(cfg["plant.x0"])
    k = 0
    while True:
        x = A_T @ x - Gam @ (K2H @ x) + Gam @ (K2 @ r(k * cfg["sim.period"] + times))
        if np.linalg.norm(x) > cfg["sim.divergence_bound"]:
            break
        k += 1
    assert res.periods == k


def test_unstable_run_per_period_lengths_agree():
    res = run(cfg_of(**{"plant.model": "exact", "control.method": "l2", "control.mu2": 1e-5, **IDEAL}))
    assert res.verdict == "unstable"
    assert len(res.controller_us) == res.periods


# -- Simpson period error against a finer grid ---------------------------------------------------
def simpson(f, h):
    """Composite Simpson on equally spaced samples (written here; len(f) odd)."""
    assert len(f) % 2 == 1
    return h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())


def segment_maps(A, b, delta):
    """(e^{Aδ}, Γ0(δ), Γ1(δ)) for u(s) = u_i + s_i s on a segment, from scipy's expm of
    [[A, b, 0], [0, 0, 1], [0, 0, 0]] δ (written here)."""
    n = len(b)
    Z = np.zeros((n + 2, n + 2))
    Z[:n, :n], Z[:n, n], Z[n, n + 1] = A, b, 1.0
    E = expm(Z * delta)
    return E[:n, :n], E[:n, n], E[:n, n + 1]


def fine_output(cfg, x0, theta_real, sub=16):
    """y on the grid iτ + jτ/sub of one period for an FOH DAC, propagated segment by segment here."""
    T, L, M = cfg["sim.period"], cfg["sim.steps_per_period"], cfg["basis.harmonics"]
    A, b, c, d = (np.array(cfg[k], dtype=float) for k in ("plant.A", "plant.b", "plant.c", "plant.d"))
    tau = T / L
    tk = np.arange(L + 1) * tau
    cols = [np.full(tk.shape, 1 / np.sqrt(T))]
    for m in range(1, M + 1):
        cols += [np.sqrt(2 / T) * np.cos(2 * np.pi * m * tk / T), np.sqrt(2 / T) * np.sin(2 * np.pi * m * tk / T)]
    u = np.stack(cols, axis=1) @ theta_real          # u(iτ), i = 0..L (u(T) = u(0): periodic basis)
    assert cfg["dac.kind"] == "foh"
    s = np.diff(u) / tau
    Ad, g0, g1 = segment_maps(A, b, tau)
    X = np.empty((L + 1, len(b)))
    X[0] = x0
    for i in range(L):
        X[i + 1] = Ad @ X[i] + g0 * u[i] + g1 * s[i]
    y = np.empty(L * sub + 1)
    for j in range(sub):                             # offset δ_j = jτ/sub within every segment
        Ej, h0, h1 = segment_maps(A, b, j * tau / sub)
        xs = X[:-1] @ Ej.T + np.outer(u[:-1], h0) + np.outer(s, h1)
        y[j:L * sub:sub] = xs @ c + d * (u[:-1] + s * j * tau / sub)
    y[-1] = X[-1] @ c + d * u[-1]
    return y


def simpson_worst_relative_error(res):
    """max over a few periods of |Simpson on the L+1 knots − Simpson on a 16× finer grid| / reference."""
    cfg = res.config
    T, L = cfg["sim.period"], cfg["sim.steps_per_period"]
    fine = np.arange(16 * L + 1) * (T / (16 * L))   # knots every 16 fine steps: panels never straddle a kink
    r = reference_function(cfg)
    worst = 0.0
    for k in (0, 1, 2, 10, 50, 100):   # transient and steady state (where ‖e_k‖² ~ 5e-5 is smallest)
        e = fine_output(cfg, res.x[k], complex_to_real(res.theta_hat[k])) - r(k * T + fine)
        ref = simpson(e * e, T / (16 * L))
        worst = max(worst, abs(res.error_sq[k] - ref) / ref)
    return worst


def test_period_error_simpson_vs_fine_grid(exact_default):
    # Simpson's error is O((ω τ)⁴): the integrand carries harmonics up to ~2ω_M, and at L = 800 the
    # measured worst case (steady state) is ~9e-5, scaling as L⁻⁴; the 16× grid's own error is 16⁴
    # times smaller (checked: 32× gives the same digits).
    assert simpson_worst_relative_error(exact_default) < 1e-4


# -- stability of the L2 loop ---------------------------------------------------------------------
def maps_of(cfg, grid=None):
    """G, H on the grid, A_T, Γ_T in real coordinates, from the plant model directly."""
    T, M = cfg["sim.period"], cfg["basis.harmonics"]
    plant = StateSpace(cfg["plant.A"], cfg["plant.b"], cfg["plant.c"], cfg["plant.d"])
    model = PeriodModel(plant, Dac(Basis(T, M, "real"), cfg["dac.kind"], cfg["sim.steps_per_period"]))
    times = sample_times(T, 2 * M + 1, grid or cfg["basis.grid"])
    return model.G(times), model.H(times), model.A_T, model.Gamma_T, times


def l2_gain(G, mu2, H):
    """K₂H and K₂ = (μ₂I + GᵀG)⁻¹Gᵀ through the SVD of G: K₂ = V diag(s/(s² + μ₂)) Uᵀ."""
    U, s, Vt = np.linalg.svd(G, full_matrices=False)
    K2 = (Vt.T * (s / (s * s + mu2))) @ U.T
    return K2 @ H, K2


class SvdLoop:
    """ρ(F(μ₂)) for many μ₂ at once: F = A_T − Γ_T V diag(s/(s²+μ₂)) Uᵀ H."""

    def __init__(self, cfg, grid):
        G, H, self.A_T, Gam, _ = maps_of(cfg, grid)
        U, self.s, Vt = np.linalg.svd(G, full_matrices=False)
        self.left = Gam @ Vt.T          # ν × N
        self.right = U.T @ H            # N × ν

    def F(self, mu2):
        return self.A_T - (self.left * (self.s / (self.s ** 2 + mu2))) @ self.right

    def rho(self, mus):
        Fs = np.array([self.F(m) for m in mus])
        return np.max(np.abs(np.linalg.eigvals(Fs)), axis=1)


def brute_force_crossings(loop, lo=1e-8, hi=1e2, coarse=1201, fine=2001):
    """All μ₂ where ρ(F) − 1 changes sign: a coarse log scan, then a fine scan of each bracket."""
    mus = np.logspace(np.log10(lo), np.log10(hi), coarse)     # ratio 1.019 between points
    rho = loop.rho(mus)
    out = []
    for i in np.flatnonzero(np.sign(rho[:-1] - 1) != np.sign(rho[1:] - 1)):
        sub = np.geomspace(mus[i], mus[i + 1], fine)           # ratio 1 + 9.6e-6 between points
        rs = loop.rho(sub)
        j = np.flatnonzero(np.sign(rs[:-1] - 1) != np.sign(rs[1:] - 1))[0]
        out.append(float(np.sqrt(sub[j] * sub[j + 1])))
    return out


@pytest.mark.parametrize("grid,paper_value", [("open", 5e-4), ("closed", None)])
def test_critical_mu2_against_brute_force(grid, paper_value):
    cfg = cfg_of(**{"plant.model": "exact", "basis.grid": grid, **IDEAL})
    loop = L2LoopMap(cfg)
    svd = SvdLoop(cfg, grid)
    for mu2 in (1e-6, 1e-4, 5e-4, 1e-2):
        # two routes to F (normal-equation solve vs SVD): agree to rounding amplified by cond ~1e4
        np.testing.assert_allclose(loop.F(mu2), svd.F(mu2), rtol=0, atol=1e-9 * np.linalg.norm(svd.F(mu2)))
    got = critical_mu2(loop)
    ref = brute_force_crossings(svd)
    assert len(got) == len(ref) >= 1
    for a, b in zip(got, ref):
        assert a == pytest.approx(b, rel=1e-4)     # the fine scan resolves μ₂ to 1e-5 relative
    if paper_value is not None:
        # the paper: "the feedback system becomes unstable for μ₂ < 0.0005" (open-grid reading)
        assert got[0] == pytest.approx(paper_value, rel=0.05)
    # and the side of the crossing: unstable below, stable above (single crossing)
    if len(got) == 1:
        assert svd.rho([got[0] * 0.99])[0] > 1 > svd.rho([got[0] * 1.01])[0]


@pytest.mark.parametrize("basis_kind", ["complex", "real"])
@pytest.mark.parametrize("mu2", [1e-3, 1e-4])
def test_F_matches_simulation_zero_reference(basis_kind, mu2):
    """With r = 0 the L2 loop is x[k+1] = F x[k]: the exact path's states follow F^k x0."""
    periods = 8
    cfg = cfg_of(**{"plant.model": "exact", "control.method": "l2", "control.mu2": mu2,
                    "reference.sin": [], "reference.cos": [], "plant.x0": [1.0, -0.5],
                    "basis.kind": basis_kind, "sim.periods": periods, "sim.steps_per_period": 100,
                    **IDEAL})
    res = run(cfg)
    # 'poor' for μ₂ = 1e-4 (ρ(F) > 1: the error grows) and 1e-3 (worse than u = 0 from this x0)
    assert res.verdict in ("ok", "poor") and res.periods == periods
    F = L2LoopMap(cfg).F(mu2)
    x = np.array([1.0, -0.5])
    for k in range(periods):
        # F is a fixed 2×2 map; rounding in each step is ~1e-15 ‖x‖, amplified by ρ(F) ≲ 3 over 8 steps
        np.testing.assert_allclose(res.x[k], x, rtol=0, atol=1e-10 * np.linalg.norm(x))
        x = F @ x
    np.testing.assert_allclose(res.x_final, x, rtol=0, atol=1e-10 * np.linalg.norm(x))
    # the recursion is not trivial: the state moved
    assert rel(res.x_final, [1.0, -0.5]) > 1e-3


def test_F_and_g_match_simulation_with_reference():
    """With the paper's reference: x[k+1] = F x[k] + g[k], g[k] = Γ_T K₂ r[k] (K₂ via the SVD here)."""
    mu2, periods = 1e-3, 6
    cfg = cfg_of(**{"plant.model": "exact", "control.method": "l2", "control.mu2": mu2, "sim.periods": periods,
                    "sim.steps_per_period": 100, **IDEAL})
    res = run(cfg)
    G, H, A_T, Gam, times = maps_of(cfg)
    _, K2 = l2_gain(G, mu2, H)
    F = L2LoopMap(cfg).F(mu2)
    r = reference_function(cfg)
    x = np.array(cfg["plant.x0"])
    for k in range(periods):
        np.testing.assert_allclose(res.x[k], x, rtol=0, atol=1e-10 * max(np.linalg.norm(x), 1.0))
        x = F @ x + Gam @ (K2 @ r(k * cfg["sim.period"] + times))
    np.testing.assert_allclose(res.x_final, x, rtol=0, atol=1e-10 * np.linalg.norm(x))


# -- a plant with feedthrough: y at the knots ----------------------------------------------------
THIRD_ORDER_D = {"plant.A": [[0, 1, 0], [0, 0, 1], [-6, -11, -6]], "plant.b": [0, 0, 1],
                 "plant.c": [2, -1, 0.5], "plant.d": 0.25, "plant.x0": [0, 0, 0],
                 "sim.periods": 2, "sim.steps_per_period": 100, **IDEAL}


def test_feedthrough_foh_fmu_matches_exact():
    """d ≠ 0 with a continuous (FOH) input: the recorded y and the period errors agree (FMU_RTOL)."""
    ex = run(cfg_of(**{**THIRD_ORDER_D, "plant.model": "exact"}))
    fmu = run(cfg_of(**{**THIRD_ORDER_D, "plant.model": "fmu"}))
    assert rel(fmu.x_final, ex.x_final) < FMU_RTOL
    np.testing.assert_allclose(fmu.error_sq, ex.error_sq, rtol=FMU_RTOL)


def test_feedthrough_zoh_fmu_matches_exact():
    ov = {**THIRD_ORDER_D, "dac.kind": "zoh"}
    ex = run(cfg_of(**{**ov, "plant.model": "exact"}))
    fmu = run(cfg_of(**{**ov, "plant.model": "fmu"}))
    assert rel(fmu.x_final, ex.x_final) < FMU_RTOL            # the plant itself is the same ...
    np.testing.assert_allclose(fmu.error_sq, ex.error_sq, rtol=FMU_RTOL)   # ... the recorded y is not


def test_exact_maps_are_built_once_per_plant_and_dac():
    """A sweep's runs share the exact maps of one plant and DAC (read-only); another DAC gets its own."""
    from cosim.model.basis import Basis
    from cosim.model.dac import Dac
    from cosim.model.lti import paper_plant
    from cosim.plant.exact import ExactPlant
    dac = Dac(Basis(2 * np.pi, 3, "complex"), "foh", 28)
    a, b = ExactPlant(paper_plant(), dac, np.zeros(2)), ExactPlant(paper_plant(), dac, np.ones(2))
    assert a.G_grid is b.G_grid and a.A_T is b.A_T and not a.G_grid.flags.writeable
    c = ExactPlant(paper_plant(), Dac(Basis(2 * np.pi, 3, "complex"), "zoh", 28), np.zeros(2))
    assert c.G_grid is not a.G_grid and not np.array_equal(c.G_grid, a.G_grid)


def test_keep_decides_what_the_result_holds():
    """``keep='scalars'`` holds no per-period vectors (memory flat over long runs), yet a hook sees each
    period's vectors as it completes, the same as a run that keeps them all."""
    cfg = cfg_of(**{"plant.model": "exact", "sim.periods": 6})
    seen = []
    lean = run(cfg, keep="scalars", on_period=lambda k, r: seen.append(r.vectors(k)))
    full = run(cfg, keep="traces")
    assert lean.theta == [] and lean.theta_hat == [] and lean.traces == []
    assert lean.error_sq == full.error_sq and lean.nonzeros == full.nonzeros
    for k, v in enumerate(seen):
        np.testing.assert_array_equal(v.theta, full.theta[k])
        np.testing.assert_array_equal(v.theta_hat, full.theta_hat[k])
        np.testing.assert_array_equal(v.trace.y, full.traces[k].y)
    with pytest.raises(KeyError, match="keep"):
        lean.vectors(0)
    default = run(cfg)
    assert len(default.theta) == 6 and default.traces == []      # vectors by default, traces on request
    with pytest.raises(ValueError, match="keep"):
        run(cfg, keep="everything")
