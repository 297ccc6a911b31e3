"""cosim-ncs: networked feedback control with sparse, compressed control packets.

Library use mirrors the CLI::

    from cosim import resolve, run
    result = run(resolve("paper", overrides={"plant.model": "exact"}))
    print(result.rms, result.average_sparsity)
"""
from .config import ConfigError, resolve
from .loop import Result, run

__all__ = ["ConfigError", "Result", "resolve", "run"]
