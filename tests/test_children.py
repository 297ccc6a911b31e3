"""cosim's own child interpreters run this cosim, never a ``cosim`` directory where the user stands
(cosim/children.py: ``-P`` and this cosim first on PYTHONPATH)."""
import subprocess

from cosim import children


def _decoy(tmp_path):
    (tmp_path / "cosim").mkdir()
    (tmp_path / "cosim" / "__init__.py").write_text("raise SystemExit(17)\n")
    (tmp_path / "cosim" / "record").mkdir()
    (tmp_path / "cosim" / "record" / "__init__.py").write_text("")
    (tmp_path / "cosim" / "record" / "writer.py").write_text("raise SystemExit(17)\n")


def test_a_child_imports_this_cosim_from_a_directory_holding_another(tmp_path):
    _decoy(tmp_path)
    out = subprocess.run(children.python("-c", "import cosim; print(cosim.__file__)"), cwd=tmp_path,
                         env=children.environment(), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(children.ROOT)


def test_the_recording_writer_is_this_cosim_s(tmp_path, monkeypatch):
    from cosim.record import writer
    _decoy(tmp_path)
    monkeypatch.chdir(tmp_path)
    proc = writer._spawn()
    proc.stdin.close()                 # no recording: the writer ends, whatever it says about it
    try:
        rc = proc.wait(timeout=60)
    finally:
        proc.stdout.close()
        proc.stderr_file.close()
    assert rc != 17, "the writer ran the decoy cosim of the current directory"
