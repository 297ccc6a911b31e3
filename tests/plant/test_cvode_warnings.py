"""SUNDIALS' warnings never reach stderr: each integrator logs them to a file of its own, counted by kind at
close, and a run reports them once (cosim/plant/cvode.py, cosim/loop.py ``attach_integration_report``)."""
from __future__ import annotations

import os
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
        path = cv._warn_path
        lines = cv.close()
        print(path)
        print(len(lines), warning_kind(lines[0]))
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert r.stderr == ""                                                   # before: a [WARNING] line per step
    path, summary = r.stdout.splitlines()
    n, kind = summary.split(" ", 1)
    assert int(n) >= 1 and kind.strip() == "Internal t = # and h = # are such that t + h = t on the next step. " \
                                            "The solver will continue anyway."
    assert not os.path.exists(path)                                        # the log file is removed


def test_a_run_reports_its_solver_warnings_once():
    from cosim.loop import attach_integration_report
    from cosim.results import Result

    class Plant:
        solver_warnings = {"Internal t = # and h = # are such that t + h = t on the next step.": 1090, "other #": 2}
    res = Result(config=None)
    attach_integration_report(res, Plant())
    assert res.extra["solver_warnings"]["count"] == 1092
    line, = res.extra["report_lines"]
    assert line.startswith("CVODE               1092 warnings in the run (1090× “Internal t = #") and "1 other kinds" in line


def test_a_corrupt_fmu_archive_is_named_and_leaves_no_extraction(tmp_path, capsys):
    """A corrupt member inside the FMU's zip: a clear error (exit 2) naming the file and what to do, not an
    'internal error' (exit 3), and no half-extracted cosim-fmu-* directory left behind."""
    import tempfile
    import zipfile

    from cosim.cli import main
    from cosim.plant.build import build_plant_fmu
    good = build_plant_fmu("2.0")
    z = zipfile.ZipFile(good)
    info = next(i for i in z.infolist() if i.filename.endswith(".so"))
    data = bytearray(good.read_bytes())
    data[info.header_offset + 30 + len(info.filename) + len(info.extra) + 100] ^= 0xFF
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(bytes(data))
    pattern = os.path.join(tempfile.gettempdir(), "cosim-fmu-*")
    import glob
    before = set(glob.glob(pattern))
    assert main(["run", "--set", f"plant.fmu={bad}", "sim.periods=2", "--no-rerun", "--quiet",
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot be extracted" in err and str(bad) in err and "internal error" not in err
    assert set(glob.glob(pattern)) == before and not (tmp_path / "out").exists()
