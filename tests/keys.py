"""Key files for the tests, written as a user must write them: private (mode 600), random."""
from __future__ import annotations

import os
from pathlib import Path


def write_key(path: str | Path, key: bytes | None = None, hex_text: bool = False) -> bytes:
    """A fresh (or the given) 32-byte key in ``path``, mode 600, raw or as 64 hex digits; returns the key."""
    key = os.urandom(32) if key is None else key
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, key.hex().encode() if hex_text else key)
    finally:
        os.close(fd)
    os.chmod(path, 0o600)
    return key
