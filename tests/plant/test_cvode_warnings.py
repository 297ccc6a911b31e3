"""SUNDIALS' warnings never reach stderr: each integrator logs them to a file of its own, counted by kind at
close, and a run reports them once (cosim/plant/cvode.py, cosim/loop.py ``attach_solver_warnings``)."""
from __future__ import annotations

import glob
import subprocess
import sys
import textwrap


def test_a_t_plus_h_equals_t_warning_is_counted_not_printed(tmp_path):
    script = textwrap.dedent("""
        import numpy as np
        from cosim.plant.cvode import Cvode, warning_kind
        def rhs(t, x, dx):
            dx[0] = -1e12 * (x[0] - 1.0)
        cv = Cvode(1, 0, rhs, None, 1e-10, 1e-14)
        cv.restart(1e8, np.array([0.0]))        # h ≈ 1e-16 at t = 1e8: "t + h = t on the next step"
        cv.advance(1e8 + 1e-6, 1e8 + 1e-6)
        lines = cv.close()
        print(len(lines), warning_kind(lines[0]))
    """)
    before = set(glob.glob("/tmp/cosim-cvode-*"))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert r.stderr == ""                                                   # before: a [WARNING] line per step
    n, kind = r.stdout.split(" ", 1)
    assert int(n) >= 1 and kind.strip() == "Internal t = # and h = # are such that t + h = t on the next step. " \
                                            "The solver will continue anyway."
    assert set(glob.glob("/tmp/cosim-cvode-*")) <= before                 # the log file is removed


def test_a_run_reports_its_solver_warnings_once():
    from cosim.loop import attach_solver_warnings
    from cosim.results import Result

    class Plant:
        solver_warnings = {"Internal t = # and h = # are such that t + h = t on the next step.": 1090, "other #": 2}
    res = Result(config=None)
    attach_solver_warnings(res, Plant())
    assert res.extra["solver_warnings"]["count"] == 1092
    line, = res.extra["report_lines"]
    assert line.startswith("CVODE               1092 warnings in the run (1090× “Internal t = #") and "1 other kinds" in line
