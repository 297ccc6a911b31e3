"""No process is left in a command's process group once the command has ended (issue 30, item 5).

Each command starts in a session of its own, as a terminal's job, with the smallest input that exercises it.
When it has been waited for, psutil must find no process of that session, alive or a zombie: the command
waits for every process it started before it exits, so the session is empty by construction, and no grace is
needed (a grace would hide the two orphans this caught, both of which end on their own a moment after the
command: multiprocessing's resource tracker, started by a local pool or a LocalCluster, and the recording
writer that ``cosim run`` starts ahead, when the run then refused its configuration; init reaps them later).
"""
import os
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[2]
SPEC = '[base]\nset = {"plant.model" = "exact", "sim.periods" = 10}\n[[zip]]\n"sim.seed" = [1, 2]\n'


def command(name: str, tmp: Path) -> tuple[list[str], int]:
    """``cosim`` arguments for ``name`` writing below ``tmp``, and the exit status they end with."""
    if name == "sweep":
        (tmp / "spec.toml").write_text(SPEC)
        return ["sweep", str(tmp / "spec.toml"), "--out", str(tmp / "sweep"), "--quiet"], 0
    return {
        "reproduce": (["reproduce", "--quick", "--quiet", "--out", str(tmp / "reproduction.md")], 0),
        "figures": (["figures", "--quick", "--quiet", "--out", str(tmp / "figures")], 0),
        "hil": (["hil", "--set", "plant.model=exact", "sim.periods=20", "--time-scale", "50", "--quiet", "--out",
                 str(tmp / "hil")], 0),
        # refused after its recording's writer was started ahead (cosim.entry)
        "run refused": (["run", "--set", "control.mu=-1", "--out", str(tmp / "run")], 2),
    }[name]


def session(sid: int) -> dict[int, dict]:
    """The processes of session ``sid`` (zombies included): pid → ppid, status, command line."""
    found = {}
    for p in psutil.process_iter(["ppid", "status", "cmdline"]):
        try:
            if os.getsid(p.pid) == sid:
                found[p.pid] = p.info
        except (ProcessLookupError, PermissionError):
            pass
    return found


@pytest.mark.parametrize("name", ["reproduce", "figures", "sweep", "hil", "run refused"])
def test_a_command_leaves_no_process_in_its_group(tmp_path, name):
    args, status = command(name, tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        _, err = proc.communicate(timeout=600)       # a guard against a hang, not a timing assumption
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait()
    assert proc.returncode == status, err
    left = session(proc.pid)
    assert left == {}, f"cosim {name} ended before these processes of its group: {left}"
