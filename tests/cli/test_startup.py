"""What a command imports before it does its work (issue 30): ``cosim --help`` and ``cosim keys`` start without
numpy, and ``cosim run`` without the packages that only other commands use.  Each command runs in a fresh
interpreter through the entry point, which names the packages it loaded once the command has ended; the tests
assert on those names, never on a time (a test must not depend on the clock or the load)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: ``cosim ARGS`` through the entry point, then the top-level packages the process imported, as the last line
#: of stderr
PROBE = """import json, sys
from cosim.entry import main
try:
    code = main(sys.argv[1:])
except SystemExit as e:                  # --help ends in argparse's exit
    code = e.code
print("imported", json.dumps(sorted({m.split(".")[0] for m in sys.modules})), file=sys.stderr)
sys.exit(code)
"""

#: what ``cosim --help`` and ``cosim keys`` must not wait for: numpy alone takes ≈ 0.1 s to import
HEAVY = {"numpy", "scipy", "matplotlib", "pandas", "pyarrow", "dask", "distributed", "fmpy", "pymavlink", "rerun",
         "tqdm"}
#: what a plain ``cosim run`` does not use: the figures, the sweep tables, Dask
NOT_IN_A_RUN = {"matplotlib", "pandas", "pyarrow", "dask", "distributed"}


def imported_by(*args: str) -> set[str]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    last = proc.stderr.splitlines()[-1]
    assert last.startswith("imported "), proc.stderr
    return set(json.loads(last.split(" ", 1)[1]))


@pytest.mark.parametrize("args", [["--help"], ["keys", "--help"], ["keys"], ["run", "--help"]],
                         ids=lambda a: " ".join(a))
def test_help_and_keys_import_no_numpy(args):
    """The whole command line (every command's arguments and help) is built from light modules."""
    got = imported_by(*args)
    assert "cosim" in got and "argparse" in got          # the probe sees what the command imported
    assert got & HEAVY == set()


def test_a_run_imports_none_of_what_only_other_commands_use(tmp_path):
    got = imported_by("run", "paper", "--no-rerun", "--quiet", "--out", str(tmp_path / "run"))
    assert (tmp_path / "run" / "summary.json").exists()
    assert "numpy" in got and "fmpy" in got               # it did run the loop on the FMU plant
    assert got & NOT_IN_A_RUN == set()
