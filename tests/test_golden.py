"""The paper's loop at zero delay against numbers stored from the loop as it was before actuation at
arrival existed (``tests/golden/paper_loop.json``, written by ``tools/golden.py --commit 680e568^``, the
commit before it; the file names the versions and the CPU it was written on).

A stored number is compared within a tolerance derived from the computation (``tests/rounding.py``): the
per-period rounding bound of the law (N·κ·ε for the L2 near-inverse, 4·T·N·ε for FISTA) and of the plant,
times the loop's measured amplification of such an error over the run, times 10.  Runs with θ̂ = θ compare
to that bound; the runs through the float32 codec also allow its rounding step where a θ within the bound
could round to another float32 (checked on the run itself).  Vectors are compared normwise.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cosim.config import resolve
from cosim.loop import run
from tests.rounding import quantities, relative_deviation, tolerances

GOLDEN = json.loads((Path(__file__).resolve().parent / "golden" / "paper_loop.json").read_text())
RUNS, PROVENANCE = GOLDEN["runs"], GOLDEN["provenance"]
WRITTEN = (f"stored by {PROVENANCE['commit'][:12]} on {PROVENANCE['cpu']} (numpy {PROVENANCE['numpy']}, "
           f"OpenBLAS {PROVENANCE['openblas_numpy']}, SIMD {'/'.join(PROVENANCE['numpy_simd'])})")


def stored(g: dict, name: str) -> np.ndarray:
    return np.atleast_1d(np.asarray(g[name], dtype=float))


@pytest.fixture(scope="module", params=sorted(RUNS))
def golden(request):
    """A golden run's stored numbers, today's run of its configuration and the derived tolerances."""
    g = RUNS[request.param]
    cfg = resolve(overrides=g["overrides"])
    r = run(cfg)
    return request.param, g, r, tolerances(cfg, r)


def test_zero_delay_reproduces_the_golden_numbers(golden):
    """Zero delay (no channel, the ideal link or a lossy one whose frames arrive at kT), no compute time."""
    name, g, r, tol = golden
    assert r.periods == len(g["error_sq"])
    fresh = quantities(r)
    for q, value in fresh.items():
        dev = relative_deviation(value, stored(g, q))
        assert dev <= tol.tol[q], f"{name}: {q} deviates by {dev:.3g}; {tol.explain(q)}; {WRITTEN}"
    assert all(t[3] == 0.0 for t in r.timing if t[3] is not None)    # every θ̂ acted from kT


def test_the_tolerance_is_tight_and_fails_beyond_it(golden):
    """The derived tolerance is what the comparison needs and no more: θ[50] moved by 10× it fails, and
    it stays below what a change of the law makes: μ or μ₂ moved by 1e-6 relative with θ̂ = θ, by 1e-3
    through the codec (whose rounding step the tolerance allows)."""
    name, g, r, tol = golden
    theta = stored(g, "theta_50")
    direction = np.random.default_rng(0).standard_normal(theta.size)
    moved = theta + 10 * tol.tol["theta_50"] * np.linalg.norm(theta) * direction / np.linalg.norm(direction)
    assert relative_deviation(quantities(r)["theta_50"], moved) > tol.tol["theta_50"]
    key = "control.mu2" if r.config["control.method"] == "l2" else "control.mu"
    change = 1e-6 if tol.codec_stable else 1e-3
    other = run(r.config.replace(**{key: r.config[key] * (1 + change)}))
    dev = relative_deviation(quantities(other)["theta_50"], theta)
    assert dev > tol.tol["theta_50"], (name, key, dev, tol.explain("theta_50"))
    if tol.codec_stable:      # θ̂ = θ, or no θ close enough to a float32 midpoint: the rounding bound itself
        assert max(tol.tol.values()) < 1e-9, tol.tol


def test_the_golden_names_where_it_was_written():
    for key in ("commit", "python", "numpy", "scipy", "fmpy", "cpu", "numpy_simd", "openblas_numpy"):
        assert PROVENANCE[key], key
