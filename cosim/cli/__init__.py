"""``cosim`` command line: run the paper's experiment and its analyses; one module per command.

    cosim run [PRESET | FILE.toml] [--method l1|l2|l2-truncated] [--set key=value ...] [--out DIR] [--view]
    cosim view DIR      open the rerun viewer on a finished run
    cosim stability [PRESET | FILE.toml] [--set ...] [--out DIR] [--method l2|l1]   L2 ρ(F), or the ℓ1 certificate
    cosim stability-map SPEC.toml ...                   the ℓ1 loop's stability map (runs + certificate + L2)
    cosim frame [PRESET | FILE.toml] [--k 50 | --theta JSON]   the wire layout of θ[k]'s frames
    cosim hil [PRESET | FILE.toml] [--time-scale S]    controller and plant as processes over UDP
    cosim node plant|controller ...                    one node of a HIL run
    cosim figures --out DIR [--fmu]                     the paper's Figs. 2-4 (PNG + CSV)
    cosim reproduce [--out docs/reproduction.md]       check each numerical claim of the paper
    cosim delays [--out docs]                          RMS against link rate and delay (± compensation)
    cosim probe FILE.fmu [--identify]                  an FMU's interface (and identified model)
    cosim sweep SPEC.toml --out DIR [--dask ADDR|local]  many runs: one row each in DIR/results.parquet
    cosim fleet SPEC.toml --out DIR                     many loops sharing one medium
    cosim capacity [--out docs]                        how many loops one medium carries (docs/fleet.md)
    cosim ppc [--out docs]                             packetized predictive control under loss (docs/ppc.md)
    cosim tradeoff DIR [DIR ...]                        the bits-versus-control study from sweep tables
    cosim keys          every configuration key with its default and meaning

Each command module has ``register(subparsers)``; the arguments they share are in ``cosim.cli.args``.
A command module imports at module level only what its arguments and help need, never numpy (the defaults it
prints come from light modules: ``cosim.studies.defaults``, ``cosim.exits``, ``cosim.network.keys``), and its
implementation when the command runs: building the whole command line, as ``cosim --help`` and ``cosim keys``
do, then costs ≈ 0.1 s, not the ≈ 0.4 s of numpy, scipy and the studies (``tests/cli/test_startup.py``).

``main`` turns the project's errors into one ``cosim: ...`` line (exit 2 for a setup that cannot run, a bad
``--dask``/``--workers`` included, 1 for an FMI call that failed, 3 for a bug: ``COSIM_TRACEBACK=1`` shows its
traceback) and Python warnings into ``warning: ...`` lines.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import warnings
from typing import Iterator

from ..config import ConfigError
from . import (capacity, delays, figures, fleet, frame, hil, keys, node, ppc, probe, reproduce, run, stability,
               stability_map, sweep, tradeoff, view)

#: the order of ``cosim --help``
COMMANDS = (run, view, stability, stability_map, frame, keys, probe, figures, reproduce, delays, sweep, fleet,
            capacity, ppc, tradeoff, node, hil)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description="Co-simulation of networked feedback control with "
                                "sparse, compressed control packets (Nagahara et al., compressive sampling).")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return p


@contextlib.contextmanager
def one_line_warnings() -> Iterator[None]:
    """Python warnings as ``warning: <message>`` on stderr, without the file:line and source line of
    the default format (a user reads the message, not where in cosim it was raised)."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warning: {message}", file=file or sys.stderr)
    previous = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = previous


def main(argv: list[str] | None = None) -> int:
    from ..plant.errors import FmuBuildError, FmuError, FmuSetupError
    from ..sweep.base import EngineError
    args = build_parser().parse_args(argv)
    try:
        with one_line_warnings():
            return args.func(args)
    except ConfigError as e:
        print(f"cosim: configuration error: {e}", file=sys.stderr)
        return 2
    except EngineError as e:    # --dask / --workers: a bad choice, or a cluster that cannot be reached
        print(f"cosim {args.command}: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, FmuSetupError, FmuBuildError) as e:
        print(f"cosim: {e}", file=sys.stderr)
        return 2
    except FmuError as e:
        print(f"cosim: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # `cosim ... | head`: the reader left; the run's files are written
        sys.stderr.close()
        return 0
    except Exception as e:  # noqa: BLE001 - the last resort: a bug, said as one line and how to see it
        if os.environ.get("COSIM_TRACEBACK"):
            raise
        print(f"cosim {args.command}: internal error ({type(e).__name__}: {e}); this is a bug in cosim, not in "
              "your settings: run again with COSIM_TRACEBACK=1 for the traceback, and report it", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
