"""The period error ‖e_k‖² = ∫₀ᵀ e² dt across the DAC's jumps (cosim.model.metrics.PeriodError), and the one
convention for u at the knots (PeriodTrace.u = right limits, u_left = left limits) on every plant path.

The reference integral is computed here, independently of the project's quadrature and plant maps: the
period's hold program (read off the trace: value and slope per step) is propagated step by step with scipy's
expm of the augmented system [[A, b, 0], [0, 0, 1], [0, 0, 0]], and e² is integrated on each step by
composite Simpson on 64 sub-steps — inside a step the integrand is smooth, so the only error is Simpson's
on a 64× finer grid (relative ~1e-11 here).  The reconstruction is checked against the trace's y first.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from cosim import resolve, run
from cosim.assemble import reference_function
from cosim.model.dac import Dac
from cosim.model.basis import Basis
from cosim.model.metrics import PeriodError, newton_cotes_weights, simpson_weights

SUB = 64


def segment_maps(A, b, delta):
    """(e^{Aδ}, Γ0(δ), Γ1(δ)) for u(s) = u_i + s_i·s on a step (written here)."""
    n = len(b)
    Z = np.zeros((n + 2, n + 2))
    Z[:n, :n], Z[:n, n], Z[n, n + 1] = A, b, 1.0
    E = expm(Z * delta)
    return E[:n, :n], E[:n, n], E[:n, n + 1]


def program_of(trace, kind, tau):
    """(value, slope) per step from the trace: u(iτ⁺) and, for FOH, (u((i+1)τ⁻) − u(iτ⁺)) / τ."""
    values = np.asarray(trace.u[:-1], dtype=float)
    if kind == "zoh":
        return values, np.zeros_like(values)
    return values, (np.asarray(trace.u_left[1:]) - values) / tau


def reference_error_sq(cfg, x0, trace, t0):
    """∫ e² over one period, step by step (module docstring); and y(iτ⁻) at the knots for the check."""
    A, b, c = (np.atleast_1d(np.array(cfg[k], dtype=float)) for k in ("plant.A", "plant.b", "plant.c"))
    A = A.reshape(len(b), len(b))
    d = float(cfg["plant.d"])
    T, L = cfg["sim.period"], cfg["sim.steps_per_period"]
    tau = T / L
    values, slopes = program_of(trace, cfg["dac.kind"], tau)
    r = reference_function(cfg)
    maps = [segment_maps(A, b, j * tau / SUB) for j in range(SUB + 1)]
    w = simpson_weights(SUB, tau / SUB)
    x = np.array(x0, dtype=float)
    total, y_knots = 0.0, [None]
    for i in range(L):
        e2 = np.empty(SUB + 1)
        for j, (E, g0, g1) in enumerate(maps):
            delta = j * tau / SUB
            xs = E @ x + g0 * values[i] + g1 * slopes[i]
            e2[j] = (c @ xs + d * (values[i] + slopes[i] * delta) - r(t0 + i * tau + delta)) ** 2
        total += w @ e2
        E, g0, g1 = maps[-1]
        x = E @ x + g0 * values[i] + g1 * slopes[i]
        y_knots.append(c @ x + d * (values[i] + slopes[i] * tau))
    return total, np.array(y_knots[1:])


def loop_run(dac, rule, knot, d=0.0, periods=3):
    T = 2 * np.pi
    tau = T / 800
    return run(resolve(overrides={"plant.model": "exact", "sim.periods": periods, "dac.kind": dac,
                                  "channel.dropout": rule, "channel.delay_s": (knot - 0.5) * tau, "plant.d": d,
                                  "channel.value_coding": "float32"}), keep="traces")


# -- the rule --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", range(1, 10))
def test_newton_cotes_pieces_are_exact_to_their_order(n):
    w = newton_cotes_weights(n, 0.3)
    x = np.arange(n + 1) * 0.3
    order = 1 if n == 1 else 3                     # the trapezoid is exact for lines; the others for cubics
    for p in range(order + 1):
        assert w @ x ** p == pytest.approx(x[-1] ** (p + 1) / (p + 1), rel=1e-13)
    if n > 1:                                      # and not for x⁴: the order is what it says
        assert w @ x ** 4 != pytest.approx(x[-1] ** 5 / 5, rel=1e-9)


@pytest.mark.parametrize("kind", ["foh", "zoh", "ideal"])
@pytest.mark.parametrize("switch", [0, 1, 2, 13, 14, 797, 798, 799, 800])
def test_piece_weights_integrate_a_jump_exactly(kind, switch):
    """A function that is a different cubic on each side of the switch knot integrates exactly (FOH/ideal;
    a piece of one step — ZOH's every step, a switch at knot 1 or L − 1 — is a trapezoid: exact for a line)."""
    dac = Dac(Basis(2 * np.pi, 3, "real"), kind, 800)
    pe = PeriodError(dac)
    w_left, w_right = pe.weights(switch)
    t = dac.knot_times
    ts = t[switch] if 0 < switch < 800 else 0.0
    lines_pre, lines_post = kind == "zoh" or switch == 1, kind == "zoh" or switch == 799
    f_pre = (lambda s: 1 + s) if lines_pre else (lambda s: 1 + s - 0.3 * s ** 2)
    f_post = (lambda s: -2 + 0.5 * s) if lines_post else (lambda s: -2 + 0.5 * s + 0.1 * s ** 3)
    left = np.where(t <= ts, f_pre(t), f_post(t))          # e(iτ⁻)
    right = np.where(t < ts, f_pre(t), f_post(t))          # e(iτ⁺)
    T = t[-1]
    exact = _int(f_pre, 0, ts) + _int(f_post, ts, T) if ts > 0 else _int(f_post, 0, T)
    assert w_left @ left + w_right @ right == pytest.approx(exact, rel=1e-12)
    assert (w_left + w_right).sum() == pytest.approx(T, rel=1e-14)


def _int(f, a, b, n=20000):
    x = np.linspace(a, b, n + 1)
    return simpson_weights(n, (b - a) / n) @ f(x)


# -- the loop's integral against the independent one -------------------------------------------------------
# Tolerances (relative, per period; measured over the 3 periods of every case here, L = 800):
# * FOH on the strictly proper paper plant: e is smooth on each side of the switch, order-4 rules on both
#   sides: ≤ 4.6e-6 (2e-5 asserted).  Simpson across the switch erred by 1.1e-3 (hold) to 3.9e-3 (zero) at
#   the odd knot 13 — the test fails there before the split.
# * ZOH, or any DAC through a feedthrough d ≠ 0: e has a kink at every knot (y' jumps with u, or y follows
#   u's slope changes), which knot samples cannot resolve: order 2, ≤ 5.4e-3 with d = 0 (1e-2 asserted; Simpson
#   gave the same order, 1.9e-3 to 6.2e-3), ≤ 2.4e-3 with d = 0.7 (3.5e-3 asserted; Simpson from the left
#   limits gave 7.1e-3 to 9.8e-3).
TOL = {"foh": 2e-5, "zoh": 1e-2}
TOL_FEEDTHROUGH = 3.5e-3


@pytest.mark.parametrize("dac", ["foh", "zoh"])
@pytest.mark.parametrize("rule", ["hold", "last_value", "zero"])
@pytest.mark.parametrize("knot", [13, 14])
def test_period_error_across_the_switch_is_the_exact_integral(dac, rule, knot):
    res = loop_run(dac, rule, knot)
    cfg = res.config
    T = cfg["sim.period"]
    assert res.verdict == "ok"
    for k in range(res.periods):
        assert round(res.timing[k].actuation_delay_s / (T / 800)) == knot
        ref, y = reference_error_sq(cfg, res.x[k], res.traces[k], k * T)
        np.testing.assert_allclose(res.traces[k].y[1:], y, rtol=0, atol=1e-11 * max(1.0, np.abs(y).max()))
        assert res.error_sq[k] == pytest.approx(ref, rel=TOL[dac]), (k, res.error_sq[k], ref)


@pytest.mark.parametrize("dac", ["foh", "zoh"])
@pytest.mark.parametrize("knot", [13, 14])
def test_feedthrough_jumps_are_integrated_from_their_right_limit(dac, knot):
    """d ≠ 0: y jumps with u, at the switch and (ZOH) at every knot; each piece starts from e(iτ⁺)."""
    res = loop_run(dac, "zero", knot, d=0.7)
    cfg = res.config
    for k in range(res.periods):
        ref, _ = reference_error_sq(cfg, res.x[k], res.traces[k], k * cfg["sim.period"])
        assert res.error_sq[k] == pytest.approx(ref, rel=TOL_FEEDTHROUGH), (k, res.error_sq[k], ref)


def test_identified_feedthrough_is_the_plants():
    from cosim.loop import prepare
    setup = prepare(resolve("paper", overrides={"plant.model": "fmu", "plant.model_source": "identify",
                                                "plant.d": 0.25, "sim.periods": 2}))
    try:
        assert setup.model.feedthrough == pytest.approx(0.25, rel=1e-9)
    finally:
        setup.plant.close()


# -- one convention for u at the knots ---------------------------------------------------------------------
@pytest.mark.parametrize("dac,interface", [("foh", "cs"), ("zoh", "cs"), ("ideal", "me"), ("foh", "me")])
def test_u_at_the_knots_is_the_same_on_every_plant_path(dac, interface):
    """u = right limits, u_left = left limits: the FMU paths record what the exact path records (before,
    the exact path recorded u(jτ⁻) and the FMU path u(jτ⁺) at the switch knot j)."""
    ov = {"sim.periods": 3, "sim.steps_per_period": 100, "dac.kind": dac, "channel.delay_s": 1.3,
          "channel.dropout": "zero", "channel.value_coding": "float32"}
    fmu = run(resolve(overrides={"plant.model": "fmu", "plant.interface": interface, **ov}), keep="traces")
    ex = run(resolve(overrides={"plant.model": "exact", **ov}), keep="traces")
    # CS steps the same program exactly; the ME integrator's y differs at ~1e-10 relative, and so does the
    # controller's θ after it (test_delay_loop's tolerance): far below the jump of 13.9 at the switch
    tol = 1e-12 if interface == "cs" else 1e-7
    for k in range(1, 3):
        a, b = fmu.traces[k], ex.traces[k]
        scale = np.abs(b.u).max()
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=tol * scale)
        np.testing.assert_allclose(a.u_left, b.u_left, rtol=0, atol=tol * scale)
        j = 21                                       # 1.3 s = 20.7 τ: the knot after it
        assert b.u_left[j] == pytest.approx(0.0, abs=1e-15)      # the zero rule played up to the switch
        assert abs(b.u[j]) > 1e-3                                # θ̂[k] from it on
        jumps = set(np.flatnonzero(b.u != b.u_left))
        assert jumps == {j} if dac != "zoh" else j in jumps and jumps <= set(range(1, 100))
