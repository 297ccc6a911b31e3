"""Does the suite's verdict depend on the BLAS kernel, numpy's SIMD dispatch, threads or load?  Run it and see.

    python tools/portability.py                       # make test under each kernel below, then 2 BLAS threads
    python tools/portability.py --load 2              # the same with two busy-loop processes beside it
    python tools/portability.py --repeat 20 --load 2 -k ctrl_c tests/sweep/test_sweep.py
                                                      # one test 20 times in a row under load

Each configuration is one ``make test`` (or, with ``-k``/paths, one pytest of those tests) with its
environment: ``OPENBLAS_CORETYPE`` = Prescott (SSE3), Nehalem (SSE4.2), Sandybridge (AVX), Haswell (AVX2),
SkylakeX (AVX-512) — those this CPU can run, read from /proc/cpuinfo —, one with numpy's AVX2/FMA/AVX-512
loops switched off as well (``NPY_DISABLE_CPU_FEATURES``: what an older CPU's numpy dispatches), and one
with ``OPENBLAS_NUM_THREADS=2``.  ``--load N`` keeps N busy-loop processes running throughout.  Prints one
line per configuration (passed/failed counts, wall time) and exits 1 if any failed.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: OpenBLAS kernel → the CPU flag it needs
CORETYPES = {"Prescott": "sse3", "Nehalem": "sse4_2", "Sandybridge": "avx", "Haswell": "avx2",
             "SkylakeX": "avx512f"}
OLD_NUMPY = "AVX512F AVX512CD AVX512_SKX AVX2 FMA3"


def cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                return flags | ({"sse3"} if "pni" in flags else set())
    except OSError:
        pass
    return set()


def configurations(flags: set[str]) -> list[tuple[str, dict[str, str]]]:
    out = [(f"OPENBLAS_CORETYPE={c}", {"OPENBLAS_CORETYPE": c}) for c, need in CORETYPES.items() if need in flags]
    out.append((f"OPENBLAS_CORETYPE=Prescott NPY_DISABLE_CPU_FEATURES='{OLD_NUMPY}'",
                {"OPENBLAS_CORETYPE": "Prescott", "NPY_DISABLE_CPU_FEATURES": OLD_NUMPY}))
    out.append(("OPENBLAS_NUM_THREADS=2", {"OPENBLAS_NUM_THREADS": "2"}))
    return out


def busy() -> None:
    while True:
        pass


def summary(text: str) -> str:
    """pytest's last line: '1077 passed, 2 failed in 300.1s'."""
    lines = [ln for ln in text.splitlines() if re.search(r"\d+ (passed|failed|error)", ln)]
    return lines[-1].strip("= ") if lines else "no pytest summary (see the output above)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--load", type=int, default=0, help="busy-loop processes beside the tests (default 0)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per configuration (default 1)")
    ap.add_argument("--only", choices=("kernels", "threads", "default"), help="one kind of configuration only "
                    "(default: every kernel, then 2 threads); 'default' = the environment as it is")
    ap.add_argument("-k", dest="keyword", help="pytest -k: only these tests (with PATHs: pytest, not make test)")
    ap.add_argument("paths", nargs="*", help="test files or node ids (default: make test, the whole suite)")
    args = ap.parse_args(argv)
    confs = configurations(cpu_flags())
    if args.only == "kernels":
        confs = [c for c in confs if "CORETYPE" in c[0]]
    elif args.only == "threads":
        confs = [c for c in confs if "THREADS" in c[0]]
    elif args.only == "default":
        confs = [("as is", {})]
    if args.keyword or args.paths:
        cmd = [str(ROOT / ".venv" / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
               *(["-k", args.keyword] if args.keyword else []), *args.paths]
    else:
        cmd = ["make", "-s", "test"]
    loaders = [mp.Process(target=busy, daemon=True) for _ in range(args.load)]
    for p in loaders:
        p.start()
    failed = 0
    try:
        print(f"{' '.join(cmd)}; {args.load} busy-loop processes beside it; {os.cpu_count()} cores", flush=True)
        for name, env in confs:
            for i in range(args.repeat):
                t0 = time.monotonic()
                done = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "OPENBLAS_NUM_THREADS": "1", **env},
                                      capture_output=True, text=True)
                wall = time.monotonic() - t0
                ok = done.returncode == 0
                failed += not ok
                tag = f" [{i + 1}/{args.repeat}]" if args.repeat > 1 else ""
                print(f"{'ok  ' if ok else 'FAIL'} {name}{tag}: {summary(done.stdout)} ({wall:.0f} s wall)",
                      flush=True)
                if not ok:            # what failed, and the first lines of why
                    lines = done.stdout.splitlines()
                    print("\n".join(ln for ln in lines if ln.startswith(("FAILED", "ERROR"))))
                    print("\n".join([ln for ln in lines if ln.startswith("E ")][:12]))
    finally:
        for p in loaders:
            p.terminate()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
