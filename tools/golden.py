"""Write tests/golden/paper_loop.json: the paper loop's numbers at zero delay, with where they were written.

    python tools/golden.py [--commit REV] [--out FILE]

Each run of ``RUNS`` is computed by the code of ``REV`` (default: the working tree) in a child process
whose import path is a ``git worktree`` of that commit, so a golden can come from the loop as it was before
a change (``tests/test_loop.py`` holds today's loop against it).  The file carries its provenance: the
commit, the Python, numpy, scipy and fmpy versions, the CPU, numpy's SIMD dispatch and the OpenBLAS kernels
numpy and scipy picked — what a later difference in the last digits can be traced to.  The comparison's
tolerances are not stored: the test derives them from the configuration (``tests/rounding.py``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "golden" / "paper_loop.json"

#: name → overrides of the paper preset.  θ̂ = θ (no codec) where the loop's own rounding is what is
#: compared; through the float32 codec on the ideal and the lossy link, whose tolerance allows its step.
RUNS = {
    "exact": {"plant.model": "exact", "channel.enabled": False},
    "fmu_cs": {"channel.enabled": False},
    "exact_l2": {"plant.model": "exact", "control.method": "l2", "channel.enabled": False},
    "exact_real_cold": {"plant.model": "exact", "basis.kind": "real", "control.start": "cold",
                        "channel.enabled": False},
    "exact_link": {"plant.model": "exact"},
    "exact_lossy": {"plant.model": "exact", "channel.loss": 0.2, "sim.periods": 60},
}

#: run in the child: only the interface every commit since the golden's first has (resolve, run, θ[50])
CHILD = r"""
import ctypes, glob, json, os, platform, sys
import numpy as np, scipy, fmpy
from cosim import resolve
from cosim.loop import run
from cosim.model.basis import real_coordinates

def openblas_core(module):
    libs = glob.glob(os.path.join(os.path.dirname(module.__file__) + ".libs", "lib*openblas*.so*"))
    for path in libs:
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            if hasattr(lib, name):
                fn = getattr(lib, name)
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return "unknown"

def cpu():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()

from numpy._core._multiarray_umath import __cpu_features__ as features
runs = {}
for name, overrides in json.loads(sys.argv[1]).items():
    r = run(resolve(overrides=overrides))
    assert r.verdict == "ok", (name, r.verdict, r.message)
    runs[name] = {"overrides": overrides, "rms": r.rms, "error_sq": list(r.error_sq),
                  "theta_50": real_coordinates(r.theta[50], r.config["basis.kind"]).tolist(),
                  "x_final": np.asarray(r.x_final).tolist()}
provenance = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
              "fmpy": fmpy.__version__, "machine": platform.machine(), "cpu": cpu(),
              "numpy_simd": sorted(k for k, v in features.items() if v and k.startswith(("AVX", "FMA", "SSE4"))),
              "openblas_numpy": openblas_core(np), "openblas_scipy": openblas_core(scipy),
              "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE", ""),
              "NPY_DISABLE_CPU_FEATURES": os.environ.get("NPY_DISABLE_CPU_FEATURES", "")}
print(json.dumps({"provenance": provenance, "runs": runs}))
"""


def compute(commit: str | None) -> dict:
    """The runs and the child's provenance, from the working tree or from a worktree of ``commit``."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        tree = ROOT
        if commit:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit],
                           check=True, capture_output=True)
        try:
            env["PYTHONPATH"] = str(tree)
            done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(RUNS)], cwd=tree, env=env,
                                  capture_output=True, text=True)
            if done.returncode:
                raise SystemExit(f"tools/golden.py: the runs failed at {commit or 'the working tree'}:\n"
                                 f"{done.stderr[-3000:]}")
            data = json.loads(done.stdout.splitlines()[-1])
            rev = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True)
            data["provenance"]["commit"] = rev.stdout.strip() + ("" if commit else " (+ working tree)")
        finally:
            if commit:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                               capture_output=True)
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--commit", help="compute with the code of this commit (default: the working tree)")
    ap.add_argument("--out", type=Path, default=OUT, help=f"file to write (default: {OUT.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    data = compute(args.commit)
    args.out.write_text(json.dumps(data, indent=1) + "\n")
    p = data["provenance"]
    print(f"wrote {args.out}: {len(data['runs'])} runs by {p['commit'][:12]} on {p['cpu']} "
          f"(numpy {p['numpy']}, OpenBLAS {p['openblas_numpy']}, SIMD {'/'.join(p['numpy_simd'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
