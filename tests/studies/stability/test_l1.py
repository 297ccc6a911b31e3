"""The ℓ1 loop's certificate (cosim/studies/stability/l1.py) against sampled worst cases and real runs.

* The FISTA gain bound and the one-period comparison system hold on 10 000 sampled pairs per
  configuration (random and adversarial sample sets, α pairs along Φ's weakest direction, warm starts),
  and a deliberately wrong constant (the bound without momentum) is exceeded on the same pairs.
* The envelope along the draws bounds ‖x[k]‖ of real runs (cosim.loop.run, exact path, θ̂ = θ); without
  its threshold term it does not.
* Certified configurations never diverge in their seeds; an open-loop unstable plant with μ large enough
  to zero θ is unstable for the certificate and for the runs; a plant with a non-finite A_T gets a message.
"""
from __future__ import annotations

import numpy as np
import pytest

from cosim import resolve, run
from cosim.cli import main as cli
from cosim.control.fista import lipschitz
from cosim.control.native import fista_native
from cosim.studies.stability.fista_gain import fista_gain
from cosim.studies.stability.l1 import CertificateError, L1LoopBound

PAIRS = 10_000
SETS = 500                       # sample sets per configuration, PAIRS // SETS pairs on each
EXACT = {"plant.model": "exact", "channel.enabled": False, "sim.open_loop": False}


def sample_sets(rng, N, K, count):
    """Random sets, contiguous windows and the K rows of least norm (the ill-conditioned Φ_S)."""
    for i in range(count):
        if i % 3 == 0:
            yield np.sort(rng.permutation(N)[:K])
        elif i % 3 == 1:
            s = rng.integers(0, N - K + 1)
            yield np.arange(s, s + K)
        else:
            yield None


def pair_check(bound: L1LoopBound, rng):
    """Max over PAIRS pairs of ‖δθ‖ / bound, of ‖δθ‖ / (the momentum-free constant), and of the loop-level
    ratios ‖δθ‖ / (g_α c_S ‖δx‖ + g_θ ‖δθ₀‖) and ‖δx'‖ / ((a + γ g_α c_S) ‖δx‖ + γ g_θ ‖δθ₀‖)."""
    s = bound.settings
    G, H = bound.G, bound.H
    N, n = G.shape
    K, T, warm = s.samples, s.iterations, s.start == "warm"
    g = fista_gain(T, 1.0)
    g_theta = g.theta if warm else 0.0
    eye = np.eye(bound.A_T.shape[0])
    a, gamma = np.linalg.norm(bound.A_T, 2), np.linalg.norm(bound.Gamma, 2)
    c_worst = bound.worst_case_c(eye)
    least = np.sort(np.argsort(np.einsum("ij,ij->i", G, G))[:K])
    worst = {"fista": 0.0, "wrong": 0.0, "theta": 0.0, "x": 0.0, "c": 0.0}
    for S in sample_sets(rng, N, K, SETS):
        S = least if S is None else S
        Phi = G[S]
        L = lipschitz(Phi) if s.step == "sampled" else bound.L_bound
        U, sv, _ = np.linalg.svd(Phi, full_matrices=False)
        weakest = U[:, np.sum(sv > 1e-10 * sv[0]) - 1]
        c_S = bound.c(S, eye)
        worst["c"] = max(worst["c"], c_S / c_worst)
        for j in range(PAIRS // SETS):
            scale = rng.uniform(0.01, 3.0)
            th0 = rng.normal(size=n) * scale if warm else np.zeros(n)
            dth0 = rng.normal(size=n) * rng.uniform(0, scale) if warm and j % 2 else np.zeros(n)
            if j % 4 == 0:                          # the loop's pairs: α = √w r_S − H_S x
                r = rng.normal(size=K) * bound.w
                x, dx = rng.normal(size=2) * scale, rng.normal(size=2) * rng.uniform(1e-4, 1.0) * scale
                alpha, dalpha = r - H[S] @ x, -H[S] @ dx
            else:
                alpha = rng.normal(size=K) * scale
                dalpha = (weakest if j % 4 == 1 else rng.normal(size=K)) * rng.uniform(1e-4, 1.0) * scale
                x = dx = None
            t1 = fista_native(Phi, alpha, s.mu, T, L, th0 if warm else None, groups=bound.kind)
            t2 = fista_native(Phi, alpha + dalpha, s.mu, T, L, th0 + dth0 if warm else None, groups=bound.kind)
            d = np.linalg.norm(t2 - t1)
            dq = np.linalg.norm((2.0 / L) * Phi.T @ dalpha)
            e0 = np.linalg.norm(dth0)
            worst["fista"] = max(worst["fista"], d / (g.alpha * dq + g_theta * e0))
            worst["wrong"] = max(worst["wrong"], d / (T * dq + e0))
            if dx is not None:
                ndx = np.linalg.norm(dx)
                worst["theta"] = max(worst["theta"], d / (g.alpha * c_S * ndx + g_theta * e0))
                dxn = np.linalg.norm(bound.A_T @ dx + bound.Gamma @ (t2 - t1))
                worst["x"] = max(worst["x"], dxn / ((a + gamma * g.alpha * c_S) * ndx + gamma * g_theta * e0))
    return worst


@pytest.mark.parametrize("preset, over", [
    ("paper", {}),                                                     # the paper's law: complex, warm, T = 10
    ("resonant", {"control.start": "cold", "control.iterations": 3, "control.step": "sampled"}),
    ("unstable", {"basis.kind": "real", "control.start": "cold", "control.step": "sampled"}),
    ("paper", {"basis.kind": "real", "control.iterations": 3, "control.samples": 17}),
])
def test_the_gain_bound_holds_on_sampled_pairs_and_a_wrong_constant_fails(preset, over):
    bound = L1LoopBound(resolve(preset, overrides=over))
    worst = pair_check(bound, np.random.default_rng(16))
    tol = 1 + 1e-9                               # the bound is tight at T = 1; rounding
    assert worst["fista"] <= tol and worst["theta"] <= tol and worst["x"] <= tol, worst
    assert worst["c"] <= tol, worst              # c_S over every set never above the worst-case bound
    # the same pairs find what a bound without momentum (‖δθ_T‖ ≤ T‖δq‖ + ‖δθ₀‖) misses
    assert worst["wrong"] > 1.0, worst


def test_the_gain_recursion_matches_its_closed_cases():
    g1 = fista_gain(1)
    assert (g1.alpha, g1.theta) == pytest.approx((1.0, 1.0))   # one prox step: nonexpansive in q and θ₀
    assert fista_gain(2).alpha == pytest.approx(2.0)        # β₁ = 0: two plain steps
    g = fista_gain(10, q_norm=0.0)
    assert (g.alpha, g.theta) == (1.0, 0.0)                 # Q = 0: θ_T = prox(q), θ₀ forgotten at once
    assert fista_gain(10).alpha > 10 * fista_gain(3).alpha  # the momentum's growth


def test_the_envelope_bounds_real_runs_and_the_thresholds_are_needed():
    exceeded_nominal = 0
    for preset in ("paper", "unstable", "resonant"):
        for T, mu in ((1, 0.002), (5, 0.002), (10, 0.05), (30, 0.2)):
            cfg = resolve(preset, overrides={**EXACT, "control.mu": mu, "control.iterations": T,
                                             "control.start": "cold", "sim.periods": 80, "plant.x0": [0.1, 0.0],
                                             "sim.seed": 5})
            env = L1LoopBound(cfg).envelope(80)
            result = run(cfg, keep="scalars")
            x = np.linalg.norm(np.array(result.x), axis=1)
            assert np.all(x <= env.bound[: len(x)] * (1 + 1e-9) + 1e-12), (preset, T, mu)
            exceeded_nominal += bool(np.any(x > env.nominal[: len(x)] * (1 + 1e-6) + 1e-9))
            if result.verdict == "unstable":
                assert not env.bounded, (preset, T, mu)
    assert exceeded_nominal >= 3              # the linear part alone is not a bound: the thresholds matter


def test_the_draws_replayed_are_the_runs_draws():
    from cosim.assemble import build_plant_model, control_settings, reference_function
    from cosim.control.controller import Controller
    from cosim.model.lti import PeriodModel
    cfg = resolve("paper", overrides={"sim.seed": 11})
    plant, basis, dac = build_plant_model(cfg)
    ctl = Controller(PeriodModel.shared(plant, dac), control_settings(cfg), reference_function(cfg), 11)
    seen = []
    for k in range(20):
        ctl.step(k, np.zeros(2))
        seen.append(ctl.last_samples)
    replay = L1LoopBound(cfg).draws(20)
    assert all(np.array_equal(a, b) for a, b in zip(seen, replay))


def test_fista_is_exactly_zero_inside_the_dead_zone():
    rng = np.random.default_rng(3)
    for preset, kind in (("unstable", "complex"), ("resonant", "real")):
        bound = L1LoopBound(resolve(preset, overrides={"basis.kind": kind, "control.start": "cold"}))
        R = bound.dead_zone_radius()
        N, K = bound.G.shape[0], bound.settings.samples
        for _ in range(300):
            S = np.sort(rng.permutation(N)[:K])
            x = rng.normal(size=2)
            x *= R * rng.uniform(0.0, 0.999) / np.linalg.norm(x)
            theta = fista_native(bound.G[S], -bound.H[S] @ x, bound.settings.mu, 10, bound.L_bound, groups=kind)
            assert not np.any(theta)


def test_a_certified_configuration_never_diverges_in_its_seeds():
    base = {**EXACT, "control.iterations": 1, "control.start": "cold", "control.samples": 9,
            "sim.periods": 150, "plant.x0": [1.0, -1.0]}
    cert = L1LoopBound(resolve("slow", overrides=base)).certify(draws=150)
    assert cert.verdict == "certified" and cert.margin > 0
    for seed in range(20):
        r = run(resolve("slow", overrides={**base, "sim.seed": seed}), keep="scalars")
        assert r.verdict != "unstable"
        x = np.linalg.norm(np.array(r.x), axis=1)
        assert x[-50:].max() < 10 * x[:50].max()
    # bounded on its draws (the unstable plant, T = 10, cold): each seed's own certificate and run agree
    for seed in range(20):
        cfg = resolve("unstable", overrides={**EXACT, "control.start": "cold", "sim.periods": 150, "sim.seed": seed,
                                             "plant.x0": [0.1, 0.0]})
        assert L1LoopBound(cfg).certify(draws=150).verdict == "bounded on its draws"
        assert run(cfg, keep="scalars").verdict != "unstable"


def test_an_unstable_plant_with_theta_zeroed_is_unstable_for_both():
    cfg = resolve("unstable", overrides={**EXACT, "control.mu": 1e9, "control.start": "cold", "sim.periods": 100,
                                         "plant.x0": [0.01, 0.0]})
    cert = L1LoopBound(cfg).certify(draws=100)
    assert cert.verdict == "unstable" and cert.rho_open_loop > 1
    result = run(cfg, keep="scalars")
    assert result.verdict == "unstable" and not np.any(result.theta or [])
    assert "diverged" in result.message


def test_bad_plants_get_a_message_not_a_number(capsys):
    with pytest.raises(CertificateError, match=r"A_T = e\^\{A T\} has non-finite"):
        L1LoopBound(resolve("paper", overrides={"plant.A": [[0.0, 1.0], [1e6, 0.0]]}))   # e^{1000 · 2π}: inf
    with pytest.raises(CertificateError, match="overflowing"):                          # e^{100 · 2π}: finite,
        L1LoopBound(resolve("paper", overrides={"plant.A": [[0.0, 1.0], [1e4, 0.0]]}))   # but squared it is not
    assert cli(["stability", "--method", "l1", "--set", "plant.A=[[0.0, 1.0], [1e6, 0.0]]"]) == 2
    err = capsys.readouterr().err
    assert "not finite" in err and "plant.A" in err and "Traceback" not in err
    with pytest.raises(CertificateError, match="delay_compensation"):
        L1LoopBound(resolve("paper", overrides={"control.delay_compensation": "fixed", "control.delay_s": 0.1}))


def test_the_cli_prints_verdict_margin_and_assumptions(tmp_path, capsys):
    assert cli(["stability", "unstable", "--method", "l1", "--set", "control.start=cold",
                "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "BOUNDED ON ITS DRAWS" in out and "certified margin" in out and "assumptions:" in out
    import json
    saved = json.loads((tmp_path / "stability_l1.json").read_text())
    assert saved["verdict"] == "bounded on its draws" and saved["envelope"]["rate"] < 1


def test_the_presets_are_the_plants_their_comments_claim():
    """unstable: poles +0.1, −5 (ρ(A_T) = e^{0.1·2π} ≈ 1.87); resonant: ω = 7 rad/s, ζ = 0.005 (≈ 0.80);
    slow: poles −1, −2 (e^{−2π} ≈ 0.0019), certified at T = 1; the paper's: e^{−5·2π} ≈ 2e-14."""
    unstable, resonant = (L1LoopBound(resolve(p)) for p in ("unstable", "resonant"))
    assert np.sort(np.linalg.eigvals(np.array(resolve("unstable")["plant.A"])).real) == pytest.approx([-5.0, 0.1])
    assert unstable.certify().rho_open_loop == pytest.approx(np.exp(0.1 * 2 * np.pi), rel=1e-9)
    poles = np.linalg.eigvals(np.array(resolve("resonant")["plant.A"]))
    assert np.abs(poles) == pytest.approx([7.0, 7.0]) and -poles.real / np.abs(poles) == pytest.approx([0.005] * 2)
    assert resonant.certify().rho_open_loop == pytest.approx(np.exp(-0.035 * 2 * np.pi), rel=1e-9)
    slow = L1LoopBound(resolve("slow", overrides={"control.start": "cold", "control.iterations": 1}))
    assert slow.certify().rho_open_loop == pytest.approx(np.exp(-2 * np.pi), rel=1e-9)
    assert slow.certify().verdict == "certified"              # the preset's reason to exist
    assert L1LoopBound(resolve("paper")).certify().rho_open_loop == pytest.approx(np.exp(-5 * 2 * np.pi), rel=1e-6)


def test_what_the_configuration_does_beyond_the_assumptions_is_named():
    from cosim.studies.stability.l1 import outside_assumptions
    assert outside_assumptions(resolve("paper", overrides=EXACT)) == []
    named = outside_assumptions(resolve("paper", overrides={"channel.loss": 0.2, "channel.value_coding": "uniform",
                                                            "control.compute_s": 0.1}))
    assert any("channel.loss" in n for n in named) and any("value_coding" in n for n in named)
    assert any("compute_s" in n for n in named)
    cert = L1LoopBound(resolve("paper", overrides={"channel.loss": 0.2})).certify()
    assert any("outside the assumptions" in r and "channel.loss" in r for r in cert.reasons)


@pytest.mark.parametrize("over", [
    {"plant.A": [[0, 1, 0], [0, 0, 1], [-6, -11, -6]], "plant.b": [0, 0, 1], "plant.c": [1, 0, 0],
     "plant.x0": [0.1, 0, 0]},                                                     # three states
    {"plant.A": [[0.2]], "plant.b": [1.0], "plant.c": [1.0], "plant.x0": [0.1]},   # one, unstable
    {"plant.d": 0.5},                                                              # feedthrough
    {"control.cost_scale": "integral", "basis.grid": "closed", "basis.kind": "real", "control.step": "sampled"},
    {"control.cost_scale": "nyquist", "control.sampler": "choice", "reference.offset": 1.0},
    {"dac.kind": "zoh"}, {"dac.kind": "ideal"},
], ids=["3-state", "1-state", "feedthrough", "integral-closed-real-sampled", "nyquist-choice-offset", "zoh", "ideal"])
def test_the_envelope_holds_across_plants_dacs_and_laws(over):
    for T in (1, 10):
        cfg = resolve("unstable", overrides={**EXACT, "control.start": "cold", "sim.periods": 60,
                                             "plant.x0": [0.1, 0.0], **over, "control.iterations": T})
        cert = L1LoopBound(cfg).certify(draws=60)
        result = run(cfg, keep="scalars")
        x = np.linalg.norm(np.array(result.x), axis=1)
        assert np.all(x <= cert.envelope.bound[: len(x)] * (1 + 1e-9) + 1e-12), (over, T)
        if cert.verdict in ("certified", "bounded on its draws"):
            assert result.verdict != "unstable", (over, T)


# -- what an adversarial review found: edge configurations get a verdict or a message, never a traceback ------
@pytest.mark.parametrize("preset, over", [
    ("unstable", {"control.samples": 1, "control.step": "sampled", "basis.grid": "closed", "sim.seed": 2}),
    ("paper", {"plant.A": [[0.0, 1.0], [-3.0, 0.0]], "sim.period": 1.0}),        # ρ(A_T) = 1 to rounding
    ("paper", {"plant.A": [[0, 1, 0], [0, 0, 1], [27, -27, 9]], "plant.b": [0, 0, 1], "plant.c": [1, 0, 0],
               "plant.x0": [0.1, 0, 0], "control.samples": 2, "control.iterations": 1}),   # overflowing linear part
], ids=["K=1-sampled", "undamped", "3-state-overflow"])
def test_edge_configurations_get_a_verdict(preset, over, capsys):
    cfg = resolve(preset, overrides={**EXACT, "control.start": "cold", **over})
    with np.errstate(all="ignore"):
        cert = L1LoopBound(cfg).certify(draws=cfg["sim.periods"])
    assert cert.verdict in ("certified", "bounded on its draws", "unstable", "not certified")
    import json
    args = ["stability", preset, "--method", "l1", "--set"] + [f"{k}={json.dumps(v)}"
                                                              for k, v in {**EXACT, "control.start": "cold",
                                                                           **over}.items()]
    assert cli(args) == 0, capsys.readouterr().err


def test_a_plant_the_input_does_not_reach_is_refused(capsys):
    with pytest.raises(CertificateError, match="does not reach the output"):
        L1LoopBound(resolve("paper", overrides={"plant.b": [0.0, 0.0]}))
    assert cli(["stability", "--method", "l1", "--set", "plant.c=[0.0, 0.0]"]) == 2
    assert "plant.c" in capsys.readouterr().err


def test_the_verdicts_say_what_the_runs_do():
    certified = {**EXACT, "control.iterations": 1, "control.start": "cold", "control.samples": 9, "sim.periods": 150}
    # certified, but from a state or with a reference so large that the bound passes sim.divergence_bound
    for over in ({"plant.x0": [1e9, 0.0]}, {"reference.offset": 1e7, "reference.sin": [], "reference.cos": []}):
        cert = L1LoopBound(resolve("slow", overrides={**certified, **over})).certify(draws=150)
        assert cert.verdict == "certified beyond the divergence bound", over
    # "unstable" is a prediction of the run: the period it crosses the bound in, or nothing
    cfg = resolve("unstable", overrides={**EXACT, "control.mu": 1e9, "control.start": "cold", "sim.periods": 100,
                                         "plant.x0": [0.01, 0.0]})
    cert, result = L1LoopBound(cfg).certify(draws=100), run(cfg, keep="scalars")
    k = int(result.message.split("period k=")[1].split(":")[0])
    assert cert.verdict == "unstable" and f"in period k = {k}" in " ".join(cert.reasons)
    for over in ({"plant.x0": [0.0, 0.0]},                                            # x stays at 0
                 {"plant.A": [[0.0]], "plant.b": [1.0], "plant.c": [1.0], "plant.x0": [0.5]},   # an integrator
                 {"plant.A": [[0.0, 1.0], [-26.5, 0.0]]}):                            # ρ(A_T) = 1 + rounding
        cfg = resolve("unstable", overrides={**EXACT, "control.mu": 1e12, "control.start": "cold",
                                             "sim.periods": 100, **over})
        assert L1LoopBound(cfg).certify(draws=100).verdict != "unstable", over
        assert run(cfg, keep="scalars").verdict != "unstable", over
    # the law the configuration names is said when it is not ℓ1
    cert = L1LoopBound(resolve("paper", overrides={"control.method": "l2"})).certify()
    assert any("control.method = 'l2'" in r for r in cert.reasons)


def test_the_envelope_holds_when_the_period_map_is_large():
    """‖A_T‖ = e^20: the run's rounding at that scale is inside the envelope's floating-point allowance."""
    cfg = resolve("paper", overrides={
        **EXACT, "plant.A": [[2.0]], "plant.b": [1.0], "plant.c": [1.0], "plant.x0": [0.5], "sim.period": 10.0,
        "basis.harmonics": 5, "control.samples": 9, "basis.kind": "real", "control.step": "sampled",
        "control.iterations": 10, "control.mu": 1e-6, "reference.sin": [], "reference.cos": [[1.0, 1.0]],
        "sim.periods": 40, "dac.kind": "zoh", "sim.steps_per_period": 4, "control.start": "cold"})
    for seed in range(1, 9):
        c = cfg.replace(**{"sim.seed": seed})
        env = L1LoopBound(c).envelope(40)
        x = np.linalg.norm(np.array(run(c, keep="scalars").x), axis=1)
        assert np.all(x <= env.bound[: len(x)]), seed
