"""What every configured command shares: the config source and ``--set`` overrides, the engine its runs go to
(``--dask``, ``--workers``), and the progress bar; and the whole of a study command on the engine
(``study_command``: ``cosim capacity``, ``cosim ppc``).

A command module adds these with :func:`add_config_args` and reads them back with
:func:`config_from_args`; no command imports another command's private names.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Iterable

from ..config import PRESETS, Config, parse_assignment, resolve

#: set by a command when it returns with every file it wrote closed and every process it started ended
#: (``cosim sweep``): the entry point then ends the process after its exit handlers without Python's
#: finalisation (``cosim.entry.exit_after``), which would only free memory: ≈ 0.15 s with numpy and pyarrow
#: loaded, ≈ 0.25 s more with distributed's
NOTHING_LEFT_TO_FINALISE = False


def add_config_args(p: argparse.ArgumentParser) -> None:
    """``[PRESET | FILE.toml]`` and ``--set KEY=VALUE ...``."""
    p.add_argument("config", nargs="?", default=None,
                   help=f"a preset ({', '.join(PRESETS)}; default paper) or a TOML config file")
    p.add_argument("--set", nargs="+", metavar="KEY=VALUE", action="extend",
                   help="override any config key, e.g. --set control.mu=0.01 plant.model=exact "
                        "(values are TOML: numbers, \"strings\", [lists]; `cosim keys` lists the keys)")


def config_from_args(args: argparse.Namespace, base: Iterable[str] = ()) -> Config:
    """The run configuration: preset or TOML file, then ``base`` assignments, then ``--set`` (which wins),
    then ``--method`` where the command has it.

    ``--config-json FILE`` (how ``cosim hil`` hands its nodes the resolved configuration) replaces the
    preset/file with that flat JSON of key → value.
    """
    overrides = dict(parse_assignment(s) for s in [*base, *(args.set or [])])
    if getattr(args, "method", None):
        overrides["control.method"] = args.method
    if getattr(args, "config_json", None):
        values = json.loads(Path(args.config_json).read_text())
        return resolve(preset=None, overrides={**values, **overrides}, source=args.config_json)
    source = args.config
    if source is not None and (source.endswith(".toml") or Path(source).is_file()):
        return resolve(preset=None, file=source, overrides=overrides)
    return resolve(preset=source or "paper", overrides=overrides)


def add_engine_args(p: argparse.ArgumentParser, what: str = "the runs") -> None:
    """``--dask ADDRESS|local`` and ``--workers N``: where ``what`` run (default: a local process pool over every
    core; ``cosim.sweep.engine``)."""
    p.add_argument("--dask", metavar="ADDRESS", help=f"run {what} on a Dask cluster: a scheduler address "
                                                     "tcp://HOST:PORT, or 'local' for a LocalCluster on this machine")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes of the local pool or --dask local "
                                                            "(default: every core)")


def engine_from_args(args: argparse.Namespace):
    """The engine of ``--dask`` and ``--workers`` (``with engine_from_args(args) as engine:``); a bad choice or a
    cluster that cannot be reached is an ``EngineError`` naming the flag, before anything runs."""
    from ..sweep.engine import make_engine
    return make_engine(args.dask, args.workers)


class Lines:
    """Progress off a terminal (a log, CI, a pipe): a line on stderr when the work starts (its first call), then
    at most every ``every`` seconds, one when ``done`` reaches ``total`` and, if more came after it or it never
    came, one at ``close`` — so no phase is silent, and its end is said when it comes."""

    def __init__(self, desc: str, unit: str, every: float = 10.0):
        import time
        self.desc, self.unit, self.every, self._clock = desc, unit, every, time.monotonic
        self.start = self.last = self._clock()
        self.done = self.total = None
        self.said = True                # the last call's count is on stderr already

    def __call__(self, done: int, total: int) -> None:
        now = self._clock()
        first = self.done is None
        ended = not first and self.done >= self.total
        self.done, self.total, self.said = done, total, False
        if first or (done >= total and not ended) or now - self.last >= self.every:
            self.last, self.said = now, True
            self._line(now)

    def update_to(self, k: int) -> None:
        """After period k of ``self.total`` (``period_progress``)."""
        self(k + 1, self.total)

    def _line(self, now: float, end: str = "") -> None:
        if not end and self.done >= self.total:
            end = ", done"
        print(f"{self.desc}: {self.done}/{self.total} {self.unit}s{end} ({now - self.start:.0f} s)", file=sys.stderr,
              flush=True)

    def close(self) -> None:
        if self.done is not None and not self.said:
            self._line(self._clock(), "" if self.done >= self.total else ", stopped")
        elif self.done is not None and self.done < self.total:
            self._line(self._clock(), ", stopped")


def work_progress(desc: str, unit: str, quiet: bool):
    """``progress(done, total)`` for long set-up work (the identification's probe periods): a tqdm bar on a
    terminal, periodic lines otherwise, None when quiet.  ``.close()`` when done."""
    if quiet:
        return None
    if not sys.stderr.isatty():
        return Lines(desc, unit)
    from tqdm import tqdm

    class Bar(tqdm):
        def __call__(self, done, total):
            if total != self.total:
                self.total = total
            self.update(done - self.n)
    return Bar(total=1, unit=unit, desc=desc, leave=False)


class LaterProgress:
    """``work_progress`` for a phase that may not come (the verdict's open loop): nothing is shown until its
    first call."""

    def __init__(self, desc: str, unit: str, quiet: bool):
        self.args, self.bar = (desc, unit, quiet), None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = work_progress(*self.args) or (lambda done, total: None)
        self.bar(done, total)

    def close(self) -> None:
        if hasattr(self.bar, "close"):
            self.bar.close()


def period_progress(total: int, quiet: bool, desc: str = "closed loop"):
    """Progress over the periods of one run: a tqdm bar on a terminal, ``Lines`` otherwise, None when quiet;
    ``update_to(k)`` after period k, ``.close()`` when done."""
    if quiet:
        return None
    if not sys.stderr.isatty():
        lines = Lines(desc, "period")
        lines.total = total
        return lines
    from tqdm import tqdm

    class Bar(tqdm):
        def update_to(self, k):
            self.update(k + 1 - self.n)
    return Bar(total=total, unit="period", desc=desc, leave=False)


def study_command(name: str, help: str, writes: str, quick: str, what: str, unit: str, units: str, study: str,
                  report: str | None = None):
    """The ``register`` of a study command on the engine (``cosim capacity``, ``cosim ppc``): ``--out DIR``
    (default docs) for the files ``writes`` names, ``--quick`` (a smoke test: ``quick``), the engine's flags for
    ``what`` and ``--quiet``; the command runs ``study``'s (a module name, imported when the command runs)
    ``run_study(engine, quick=, progress=)`` under a progress bar over its ``unit``\\ s, then ``report``'s (a
    module name; default ``study``) ``write_all(rows, out, command)`` with the command line that regenerates the
    files, and prints one line (``cosim NAME: N UNITS in S s; wrote ...``)."""
    def register(subparsers) -> None:
        p = subparsers.add_parser(name, help=help)
        p.add_argument("--out", metavar="DIR", default="docs", help=f"writes {writes} (default docs)")
        p.add_argument("--quick", action="store_true", help=f"a smoke test: {quick}")
        add_engine_args(p, what)
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.set_defaults(func=lambda args: run_study_command(args, name, unit, units, study, report or study))
    return register


def run_study_command(args: argparse.Namespace, name: str, unit: str, units: str, study: str, report: str) -> int:
    """What ``study_command``'s command does."""
    import importlib
    import time
    module = importlib.import_module(study)
    command = (f"cosim {name}" + (f" --out {args.out}" if args.out != "docs" else "")
               + (" --quick" if args.quick else ""))
    t0 = time.perf_counter()
    bar = work_progress(name, unit, args.quiet)
    try:
        with engine_from_args(args) as engine:
            rows = module.run_study(engine, quick=args.quick, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    paths = importlib.import_module(report).write_all(rows, args.out, command)
    print(f"cosim {name}: {len(rows)} {units} in {time.perf_counter() - t0:.0f} s; wrote "
          + ", ".join(str(p) for p in paths.values()))
    return 0
