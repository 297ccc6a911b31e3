"""Median time per call of numpy ``fista`` vs ``fista_native`` at the paper's size.

    python tools/bench_fista.py [--calls 2000] [--K 33] [--N 101] [--iterations 10]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim.control.fista import fista, lipschitz  # noqa: E402
from cosim.control.native import available, fista_native, unavailable_reason  # noqa: E402


def median_us(fn, calls: int) -> float:
    """Median wall time of ``fn()`` in µs over ``calls`` calls, after a short warm-up."""
    for _ in range(min(calls, 50)):
        fn()
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        times[i] = time.perf_counter_ns() - t0
    return float(np.median(times)) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--K", type=int, default=33)
    ap.add_argument("--N", type=int, default=101)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args()
    if not available():
        sys.exit(f"native kernel unavailable: {unavailable_reason()}")

    rng = np.random.default_rng(0)
    Phi = rng.standard_normal((args.K, args.N))
    alpha = rng.standard_normal(args.K)
    L, mu = lipschitz(Phi), 0.5
    print(f"Phi {args.K}x{args.N}, {args.iterations} iterations, median of {args.calls} calls")
    for groups in ("real", "complex"):
        ref = median_us(lambda: fista(Phi, alpha, mu, args.iterations, L, groups=groups), args.calls)
        nat = median_us(lambda: fista_native(Phi, alpha, mu, args.iterations, L, groups=groups), args.calls)
        print(f"  {groups:8s} numpy {ref:8.1f} us   native {nat:8.1f} us   speed-up {ref / nat:5.1f}x")


if __name__ == "__main__":
    main()
