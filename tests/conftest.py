"""Test-session setup: single-threaded OpenBLAS before numpy is imported (see cosim/__init__.py)."""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
