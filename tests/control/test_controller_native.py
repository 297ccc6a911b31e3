"""The one-call ℓ1 period (cosim.control.native.L1Period, used by Controller.step) against the general path.

The general path is ``Controller.l1`` + ``real_to_complex`` (numpy draws and gathers, the C FISTA kernel
or numpy): for every option of ControlSettings the one-call period must give the same bits — θ (signed
zeros included), the sample sets and the generator's state afterwards — also across reference blocks,
skipped periods, draws made in between (the HIL node's catch-up) and a mix of both paths on one
controller.  Without a C compiler the controller is the numpy fallback, unchanged.
"""
from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.control import native
from cosim.control.controller import ControlSettings, Controller
from cosim.model.basis import Basis, complex_to_real
from cosim.model.dac import Dac
from cosim.model.lti import PeriodModel, paper_plant

if not native.available():
    pytest.skip(f"native FISTA kernel unavailable: {native.unavailable_reason()}", allow_module_level=True)

T, M, L = 2 * np.pi, 50, 200
N = 2 * M + 1
REPO = Path(__file__).resolve().parents[2]


def reference(t):
    t = np.asarray(t, dtype=float)
    return np.sin(10 * t) + np.cos(5 * t)


def make(kind="complex", seed=0, one_call=True, **settings):
    model = PeriodModel(paper_plant(), Dac(Basis(T, M, kind), "foh", L))
    if one_call:
        c = Controller(model, ControlSettings(**settings), reference, seed)
        assert c._fast is not None
    else:
        saved = Controller._native_period
        Controller._native_period = lambda self: None
        try:
            c = Controller(model, ControlSettings(**settings), reference, seed)
        finally:
            Controller._native_period = saved
        assert c._fast is None
    return c


def bits(a):
    """The bit patterns of a float or complex array (so −0.0 ≠ 0.0)."""
    return np.ascontiguousarray(a).view(np.uint64)


def drive(c, ks, x0=(0.4, -1.3)):
    """θ[k] for the periods ``ks``, the state fed back through the exact period map; and the samples."""
    model = PeriodModel(paper_plant(), Dac(Basis(T, M, "real"), "foh", L))
    x = np.array(x0)
    thetas, samples = [], []
    for k in ks:
        th = c.step(k, x)
        thetas.append(th)
        samples.append(c.last_samples)
        x = model.A_T @ x + model.Gamma_T @ (complex_to_real(th) if np.iscomplexobj(th) else th)
    return thetas, samples


def assert_same(a, b, ks=range(8)):
    ta, sa = drive(a, ks)
    tb, sb = drive(b, ks)
    for x, y in zip(ta, tb):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(bits(x), bits(y))
    for x, y in zip(sa, sb):
        np.testing.assert_array_equal(x, y)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    np.testing.assert_array_equal(bits(a.theta_prev), bits(b.theta_prev))
    np.testing.assert_array_equal(bits(a.theta_sent), bits(b.theta_sent))


OPTIONS = list(itertools.product(["real", "complex"], ["cold", "warm"], ["bound", "sampled"],
                                 ["permutation", "choice"]))


@pytest.mark.parametrize("kind,start,step,sampler", OPTIONS)
def test_one_call_period_gives_the_bits_of_the_general_path(kind, start, step, sampler):
    i = OPTIONS.index((kind, start, step, sampler))
    scale, grid = ["sum", "integral", "nyquist"][i % 3], ["open", "closed"][i % 2]
    s = dict(start=start, step=step, sampler=sampler, cost_scale=scale, grid=grid, samples=33, mu=0.002)
    assert_same(make(kind, 3, True, **s), make(kind, 3, False, **s))


@pytest.mark.parametrize("samples,iterations,mu", [(1, 10, 0.002), (101, 3, 0.002), (33, 0, 0.002),
                                                   (33, 40, 0.0), (33, 10, 50.0), (32, 10, 0.01)])
def test_one_call_period_other_sizes(samples, iterations, mu):
    s = dict(samples=samples, iterations=iterations, mu=mu, start="warm", step="sampled")
    assert_same(make("complex", 1, True, **s), make("complex", 1, False, **s))
    assert_same(make("real", 1, True, **s), make("real", 1, False, **s))


def test_reference_blocks_and_skipped_periods():
    """k across the 64-period reference blocks, out of order and with gaps."""
    ks = [0, 1, 62, 63, 64, 65, 130, 7, 200, 127, 128]
    assert_same(make(start="warm"), make(start="warm", one_call=False), ks)


def test_draws_between_periods_and_mixed_paths():
    """draw_samples() between periods (the HIL node catching up) and l1() called directly on a one-call
    controller share the generator and θ[k−1] with step()."""
    x = np.array([0.2, 0.7])
    a, b = make(start="warm", sampler="choice"), make(start="warm", sampler="choice", one_call=False)
    for c in (a, b):
        c.step(0, x)
        c.draw_samples()
        c.draw_samples()
    np.testing.assert_array_equal(bits(a.step(3, x)), bits(b.step(3, x)))
    np.testing.assert_array_equal(bits(a.l1(4, x)), bits(b.l1(4, x)))           # general path on both
    np.testing.assert_array_equal(a.last_samples, b.last_samples)
    np.testing.assert_array_equal(bits(a.step(5, x)), bits(b.step(5, x)))       # warm from the l1() θ
    np.testing.assert_array_equal(a.last_samples, b.last_samples)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


def test_state_is_readable_and_settable():
    a, b = make(start="warm"), make(start="warm", one_call=False)
    assert a.last_samples is None and b.last_samples is None
    x = np.array([0.3, 0.1])
    a.step(0, x), b.step(0, x)
    kept = a.last_samples
    a.step(1, x), b.step(1, x)
    assert not np.array_equal(kept, a.last_samples)      # a copy, not a view of the next period's buffer
    theta = np.linspace(-1, 1, N)
    for c in (a, b):
        c.theta_prev = theta
        c.rng = np.random.default_rng(99)
    np.testing.assert_array_equal(bits(a.step(2, x)), bits(b.step(2, x)))
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


def test_loop_runs_are_the_same_bits(monkeypatch):
    from cosim.config import resolve
    from cosim.loop import run
    for ov in ({}, {"control.step": "sampled", "control.sampler": "choice", "basis.kind": "real"}):
        cfg = resolve("paper", overrides={"plant.model": "exact", "sim.periods": 70, **ov})
        fast = run(cfg)
        with monkeypatch.context() as m:
            m.setattr(Controller, "_native_period", lambda self: None)
            general = run(cfg)
        assert fast.periods == general.periods == 70
        for x, y in zip(fast.theta, general.theta):
            np.testing.assert_array_equal(bits(x), bits(y))
        np.testing.assert_array_equal(fast.error_sq, general.error_sq)


def test_bad_settings_raise_as_before():
    x = np.zeros(2)
    for one_call in (True, False):
        with pytest.raises(ValueError, match="mu must be finite and >= 0"):
            make(mu=-1.0, one_call=one_call).step(0, x)


def test_the_general_path_keeps_what_the_one_call_period_does_not_cover():
    for s in (dict(method="l2"), dict(method="l2-truncated"), dict(delay_compensation="fixed", delay_s=0.5)):
        assert make(**s, one_call=False)._fast is None
        model = PeriodModel(paper_plant(), Dac(Basis(T, M, "complex"), "foh", L))
        assert Controller(model, ControlSettings(**s), reference, 0)._fast is None


def test_a_numpy_that_draws_differently_falls_back(monkeypatch):
    monkeypatch.setattr(native, "draws_match_numpy", lambda *a: False)
    model = PeriodModel(paper_plant(), Dac(Basis(T, M, "complex"), "foh", L))
    assert Controller(model, ControlSettings(), reference, 0)._fast is None


# -- the sample draws ---------------------------------------------------------------------------------
@pytest.mark.parametrize("sampler", ["permutation", "choice"])
@pytest.mark.parametrize("n,K", [(101, 33), (1, 1), (2, 1), (5, 5), (101, 101), (300, 299),
                                 (20001, 33), (20001, 1000), (20001, 20001)])
def test_draws_are_numpys(n, K, sampler):
    """Fisher–Yates (permutation), Floyd + shuffle (choice) and choice's tail shuffle (n > 10000, K > n/50)."""
    assert native.draws_match_numpy(n, K, sampler, seed=n + K, periods=3)


def test_period_object_checks_and_zero_step():
    G = np.arange(35.0).reshape(7, 5)
    with pytest.raises(ValueError, match="samples must be in 1..7"):
        native.L1Period(G, samples=8, sampler="permutation", mu=0.1, iterations=3, groups="real", warm=True,
                        weight=1.0, L=1.0, rng=np.random.default_rng(0), out_complex=False, gather_phi=True)
    p = native.L1Period(G, samples=3, sampler="choice", mu=0.1, iterations=3, groups="complex", warm=True,
                        weight=1.0, L=1.0, rng=np.random.default_rng(0), out_complex=True, gather_phi=True)
    with pytest.raises(ValueError, match="reference row"):
        p.sample(0)
    p.set_reference(np.ones((2, 7)))
    p.hx[:] = np.arange(7.0)
    p.sample(1)
    np.testing.assert_array_equal(p.phi, G[p.idx])
    p.theta[:] = 1.0
    out = np.empty(5, complex)
    p.solve(0.0, out)                               # L = 0: θ acts on no sample, θ = 0
    assert not out.any() and not p.theta.any()
    with pytest.raises(ValueError, match="L must be finite"):
        p.solve(float("nan"), out)
    with pytest.raises(ValueError, match="out must be"):
        p.solve(1.0, np.empty(5))


# -- without a compiler: the numpy fallback, unchanged -------------------------------------------------
FALLBACK = """
import json
import numpy as np
from cosim.control.controller import ControlSettings, Controller
from cosim.control.fista import fista
from cosim.model.basis import Basis, complex_to_real
from cosim.model.dac import Dac
from cosim.model.lti import PeriodModel, paper_plant
model, real = (PeriodModel(paper_plant(), Dac(Basis(2 * np.pi, 50, kind), "foh", 200)) for kind in ("complex", "real"))
c = Controller(model, ControlSettings(start="warm"), lambda t: np.sin(10 * np.asarray(t)), 5)
assert c._fast is None and c.solve is fista
x, out = np.array([0.4, -1.3]), []
for k in range(4):
    th = complex_to_real(c.step(k, x))
    out.append([float(v).hex() for v in th])
    x = real.A_T @ x + real.Gamma_T @ th
print(json.dumps(out))
"""


def test_without_a_compiler_the_controller_is_the_numpy_path(monkeypatch):
    """No compiler: the numpy path runs (and gives what it gives in-process with the kernel switched off)."""
    env = {**os.environ, "CC": "/nonexistent/cc", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", FALLBACK], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    monkeypatch.setattr(native, "available", lambda: False)
    ns = {"print": lambda s: ns.setdefault("printed", s)}
    exec(FALLBACK, ns)
    assert json.loads(proc.stdout) == json.loads(ns["printed"])          # float.hex: the same bits
