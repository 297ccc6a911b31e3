"""Signing keys handled as ssh handles a private key (cosim/network/settings.py, cosim/cli/node.py): only a
private regular file of the key's size, no all-zero key, a passphrase only through its own option (SHA-256,
as MAVProxy's `signing setup`), a key pipe read bounded and interruptibly, no key with --insecure."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time

import pytest

from cosim.config import ConfigError, resolve
from cosim.network.settings import load_signing_key, load_signing_passphrase, signing_secret
from tests.keys import write_key


def private(path, data: bytes):
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.write(fd, data)
    os.close(fd)
    return str(path)


def test_a_private_key_file_is_read_raw_or_hex(tmp_path):
    key = write_key(tmp_path / "raw")
    assert load_signing_key(tmp_path / "raw") == key
    key = write_key(tmp_path / "hex", hex_text=True)
    assert load_signing_key(tmp_path / "hex") == key


@pytest.mark.parametrize("what,make,words", [
    ("fifo", lambda p: os.mkfifo(p, 0o600) or str(p), "not a regular file"),
    ("device", lambda p: "/dev/zero", "not a regular file"),
    ("directory", lambda p: os.mkdir(p, 0o700) or str(p), "not a regular file"),
    ("world-readable", lambda p: write_key(p) and os.chmod(p, 0o644) or str(p), "chmod 600"),
    ("group-writable", lambda p: write_key(p) and os.chmod(p, 0o620) or str(p), "chmod 600"),
    ("too large", lambda p: private(p, os.urandom(4096)), "more than a secret"),
    ("all zero", lambda p: private(p, bytes(32)), "all-zero key"),
    ("all zero hex", lambda p: private(p, b"0" * 64 + b"\n"), "all-zero key"),
    ("a passphrase", lambda p: private(p, b"correct horse battery staple!!\n" [:31] + b"\n"), "passphrase"),
])
def test_a_key_file_that_is_not_a_private_key_is_refused_at_once(tmp_path, what, make, words):
    path = make(tmp_path / "key")
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=words):
        load_signing_key(path)
    assert time.monotonic() - t0 < 1.0              # a FIFO without a writer, /dev/zero: no wait, no read


def test_a_passphrase_file_is_hashed_as_mavproxy_does(tmp_path):
    phrase = "correct horse battery staple"
    path = private(tmp_path / "phrase", (phrase + "\n").encode())
    key = load_signing_passphrase(path)
    assert key == hashlib.sha256(phrase.encode("ascii")).digest()     # MAVProxy: sha256(passphrase).digest()
    assert signing_secret({"signing_passphrase_file": path}) == key
    with pytest.raises(ValueError, match="at least 8"):
        load_signing_passphrase(private(tmp_path / "short", b"abc\n"))
    os.chmod(path, 0o640)
    with pytest.raises(ValueError, match="chmod 600"):
        load_signing_passphrase(path)


def test_a_key_and_a_passphrase_together_are_a_config_error(tmp_path):
    write_key(tmp_path / "k")
    phrase = private(tmp_path / "p", b"a long enough passphrase\n")
    with pytest.raises(ConfigError, match="both set"):
        resolve(overrides={"channel.signing_key_file": str(tmp_path / "k"), "channel.signing_passphrase_file": phrase})


def node(*args, pass_fds=()):
    return subprocess.Popen([sys.executable, "-m", "cosim", "node", "plant", "--listen", "127.0.0.1:0",
                             "--state-to", "127.0.0.1:9", *args], pass_fds=pass_fds, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_key_fd_mistakes_are_errors_that_start_nothing(tmp_path):
    for args, words in ((["--signing-key-fd", "2"], "stdin, stdout and stderr"),
                        (["--signing-key-fd", "9", "--insecure"], "--insecure contradicts --signing-key-fd")):
        p = node(*args)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and words in err and "READY" not in out, err
    write_key(tmp_path / "k")
    p = node("--set", f"channel.signing_key_file={tmp_path / 'k'}", "--insecure")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "--insecure contradicts" in err


def test_a_key_pipe_that_never_closes_does_not_hold_the_node_against_sigterm():
    r, w = os.pipe()                                 # the writer stays open and never writes
    try:
        p = node("--signing-key-fd", str(r), pass_fds=(r,))
        os.close(r)
        time.sleep(2.0)                              # well into the key read (imports take about a second)
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=10)
        assert time.monotonic() - t0 < 3.0
        assert p.returncode != 0 and "READY" not in out
    finally:
        os.close(w)


def test_a_node_listens_on_loopback_unless_allowed_and_never_remote_unsigned(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "cosim", "node", "plant", "--listen", "0.0.0.0:0", "--insecure",
                          "--state-to", "127.0.0.1:9"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "not IPv4 loopback" in err and "--allow-remote" in err and "READY" not in out
    p = subprocess.Popen([sys.executable, "-m", "cosim", "node", "plant", "--listen", "0.0.0.0:0", "--insecure",
                          "--allow-remote", "--state-to", "127.0.0.1:9"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "anyone on the network" in err and "READY" not in out


def test_cosim_hil_asks_twice_before_unsigned_fragmented_packets(tmp_path, capsys):
    """Unsigned reassembly can be poisoned from the controller's address: with a codec whose packets can take
    several fragments, one --insecure is refused (saying how many fragments and what to do); a codec whose
    packets always fit one frame needs it once."""
    from cosim.cli import main
    assert main(["hil", "--set", "plant.model=exact", "sim.periods=2", "--insecure", "--out", str(tmp_path / "a"),
                 "--no-rerun", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "up to 2 fragments" in err and "--insecure twice" in err and not (tmp_path / "a").exists()
    from cosim.network.settings import codec_config, worst_fragments
    cfg = resolve("paper", overrides={"channel.budget_bits": 1880})
    assert worst_fragments(cfg.n_coeffs, "complex", codec_config(cfg.section("channel"))) == 1
    cfg = resolve("paper", overrides={"control.method": "l2", "channel.value_coding": "float16"})
    assert worst_fragments(cfg.n_coeffs, "complex", codec_config(cfg.section("channel"))) == 1   # 101 × 16 bits
