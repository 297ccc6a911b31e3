"""cosim-ncs: networked feedback control with sparse, compressed control packets.

Library use mirrors the CLI::

    from cosim import resolve, run
    result = run(resolve("paper", overrides={"plant.model": "exact"}))
    print(result.rms, result.average_sparsity)
"""
import os

# The loop makes thousands of tiny LAPACK calls (2×2 expm, 101×101 solves); a multi-threaded
# OpenBLAS only adds thread hand-offs to each (a run took 2 s instead of 0.1 s on a busy 2-core
# machine).  This takes effect when cosim is imported before numpy, as the CLI does.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["ConfigError", "Result", "resolve", "run"]


def __getattr__(name: str):
    """The package face, loaded on first use, so a process that needs one small module (the
    recording's writer) does not pay for the whole loop."""
    if name in ("ConfigError", "resolve"):
        from . import config
        return getattr(config, name)
    if name == "run":
        from .loop import run
        return run
    if name == "Result":
        from .results import Result
        return Result
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
