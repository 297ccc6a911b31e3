"""Closed-loop runs for the studies, each (configuration, variant) run once (``RunCache``), kept as the
small ``Record`` the figures and the report need rather than the full ``Result`` with every trace.

A study lists the runs it reads (its ``requests``) and reads them through ``planned_runs``: on an engine its
command hands it (``cosim.sweep.engine``, not imported here: the study only calls ``map``) they run first, in
parallel, with ``run_variant`` in the workers; without one, each runs here when it is first read.  A run is
the same ``cosim.loop.run`` with one BLAS thread either way (``cosim.blas``), so the records are bit for bit
the same."""
from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from ..blas import single_threaded
from ..config import Config
from ..model.metrics import nonzeros, to_db

K_COEF = 50                                  # the period of Fig. 3 (its θ[k] is kept in every Record)


#: verdicts of a run that went through every period (``cosim.verdict``); 'unstable' and 'failed' stop early
COMPLETED = ("ok", "poor")


@dataclass
class Record:
    """What the figures and the report need from one run (a full ``Result`` keeps every trace)."""

    verdict: str
    periods: int
    rms: float
    error_sq: np.ndarray
    nz_parts: np.ndarray        # ‖θ[k]‖₀ counting real and imaginary parts
    nz_complex: np.ndarray      # ‖θ[k]‖₀ counting complex entries
    groups: np.ndarray          # nonzero groups (the units the channel sends) per period
    theta_k: np.ndarray | None  # θ[K_COEF], or None if the run did not get there

    def nonzeros(self, convention: str) -> np.ndarray:
        return self.nz_parts if convention == "parts" else self.nz_complex

    @property
    def completed(self) -> bool:
        """The run went through every period: verdict 'ok', or 'poor' (it ran, but does not control well)."""
        return self.verdict in COMPLETED

    @property
    def error_db(self) -> np.ndarray:
        return to_db(np.sqrt(self.error_sq))


def record(result) -> Record:
    th = result.theta
    return Record(verdict=result.verdict, periods=result.periods,
                  rms=float(result.rms) if result.periods else float("nan"),
                  error_sq=np.array(result.error_sq, dtype=float),
                  nz_parts=np.array([nonzeros(t, "parts") for t in th], dtype=int),
                  nz_complex=np.array([nonzeros(t, "complex") for t in th], dtype=int),
                  groups=np.array(result.groups, dtype=int),
                  theta_k=np.array(th[K_COEF]) if len(th) > K_COEF else None)


def _key(cfg: Config, variant: str) -> tuple:
    # ‖θ‖₀ is recounted from θ under both conventions, so the counting choice never re-runs the loop.
    items = [(k, repr(v)) for k, v in sorted(cfg.values.items()) if k != "metrics.nonzero_count"]
    return (variant, tuple(items))


VARIANTS = ("plain", "trunc-history", "trunc-shadow")


def l1_loop(cfg: Config, mu: float | None = None, seed: int | None = None) -> Config:
    """The ℓ1 loop of ``cfg`` (at μ and seed, when given)."""
    keys: dict = {"control.method": "l1"}
    if mu is not None:
        keys["control.mu"] = float(mu)
    if seed is not None:
        keys["sim.seed"] = int(seed)
    return cfg.replace(**keys)


def l2_loop(cfg: Config, mu2: float | None = None) -> Config:
    """The L2 loop of ``cfg`` (at μ₂, when given)."""
    return cfg.replace(**{"control.method": "l2", **({} if mu2 is None else {"control.mu2": float(mu2)})})


def run_variant(task: tuple[Config, str, list[int] | None]) -> Record:
    """One run ``(cfg, variant, schedule)`` → its ``Record``: what ``RunCache`` runs here or hands an engine's
    workers.  ``schedule``: the ℓ1 run's nonzero groups per period, which ``trunc-history`` follows.  One
    BLAS thread wherever it runs (``cosim.blas``): the same bits here as on any engine's workers."""
    from ..loop import run
    single_threaded()
    cfg, variant, schedule = task
    if variant == "plain":
        return record(run(cfg))
    if variant == "trunc-history":
        return record(run(cfg.replace(**{"control.method": "l2-truncated", "control.truncation": "history"}),
                          truncation_schedule=schedule))
    if variant == "trunc-shadow":
        return record(run(cfg.replace(**{"control.method": "l2-truncated", "control.truncation": "shadow"})))
    raise ValueError(f"unknown run variant {variant!r}")


class Failed:
    """A run that raised on an engine: ``RunCache.get`` raises its error where the run would have."""

    def __init__(self, error: BaseException):
        self.error = error


def _failed(task, error: BaseException) -> Failed:
    return Failed(error)


class RunCache:
    """Runs each (configuration, variant) once.

    Variants: ``plain`` — ``cosim.run(cfg)``; ``trunc-history`` — the truncated L2 loop
    (``control.method = l2-truncated``) driven by the sparsity history of the ℓ1 run of the same
    configuration; ``trunc-shadow`` — truncated L2 with s_k from an ℓ1 controller at the same state.

    Without an engine ``get`` runs what it has not got, here and one at a time.  Given an ``engine`` (an
    object with ``map(fn, items, on_error)`` yielding ``(index, result)`` as results arrive:
    ``cosim.sweep.engine``, made by the command), ``fill(requests)`` runs the requests on it first, and
    ``get`` then finds them; a run that raised on the engine raises in ``get``.  Same records either way.
    """

    def __init__(self, progress=None, engine=None):
        self.store: dict[tuple, Record | Failed] = {}
        self.progress = progress
        self.engine = engine
        self.runs = 0

    def get(self, cfg: Config, variant: str = "plain") -> Record:
        key = _key(cfg, variant)
        if key not in self.store:
            schedule = list(self.get(l1_loop(cfg)).groups) if variant == "trunc-history" else None
            self._keep(key, run_variant((cfg, variant, schedule)))
        rec = self.store[key]
        if isinstance(rec, Failed):
            raise rec.error
        return rec

    def pending(self, requests: Iterable[tuple[Config, str]]) -> dict[tuple, tuple[Config, str]]:
        """The runs ``requests`` need that the cache has not got (with the ℓ1 runs ``trunc-history`` follows),
        each once, in the requests' order."""
        out: dict[tuple, tuple[Config, str]] = {}
        for cfg, variant in requests:
            if variant not in VARIANTS:
                raise ValueError(f"unknown run variant {variant!r}")
            if variant == "trunc-history":
                out.setdefault(_key(l1_loop(cfg), "plain"), (l1_loop(cfg), "plain"))
            out.setdefault(_key(cfg, variant), (cfg, variant))
        return {k: r for k, r in out.items() if k not in self.store}

    def fill(self, requests: Iterable[tuple[Config, str]]) -> None:
        """Run ``requests`` on the engine (nothing without one: ``get`` runs them then): first every run but
        ``trunc-history``, the FMU runs first (the longest), then the ``trunc-history`` runs, which follow the
        ℓ1 runs of the first wave."""
        if self.engine is not None:
            self._fill(self.pending(requests))

    def _fill(self, todo: dict[tuple, tuple[Config, str]]) -> None:
        first = sorted((k for k, (_, v) in todo.items() if v != "trunc-history"),
                       key=lambda k: todo[k][0]["plant.model"] != "fmu")
        self._wave([(k, (*todo[k], None)) for k in first])
        second = []
        for k, (cfg, v) in todo.items():
            dep = self.store.get(_key(l1_loop(cfg), "plain"))
            if v == "trunc-history" and isinstance(dep, Record):     # a failed ℓ1 run fails in ``get``
                second.append((k, (cfg, v, list(dep.groups))))
        self._wave(second)

    def _wave(self, tasks: list[tuple[tuple, tuple]]) -> None:
        if not tasks:
            return
        # closed at once on Ctrl-C too: what is queued is cancelled before the engine stops its workers
        with contextlib.closing(self.engine.map(run_variant, [t for _, t in tasks], on_error=_failed)) as results:
            for i, rec in results:
                self._keep(tasks[i][0], rec)

    def _keep(self, key: tuple, rec: Record | Failed) -> None:
        self.store[key] = rec
        if isinstance(rec, Record):
            self.runs += 1
        if self.progress is not None:
            self.progress.update(1)


@contextlib.contextmanager
def planned_runs(requests: list[tuple[Config, str]], desc: str, quiet: bool = False,
                 engine=None) -> Iterator[RunCache]:
    """A ``RunCache`` with ``requests`` run on ``engine`` (when given), under a progress bar over them that
    stays up for the runs ``get`` makes later (all of them, without an engine)."""
    cache = RunCache(engine=engine)
    todo = cache.pending(requests)
    cache.progress = progress_bar(len(todo), desc, quiet)
    try:
        if engine is not None:
            cache._fill(todo)
        yield cache
    finally:
        cache.progress.close()


def progress_bar(total: int | None, desc: str, quiet: bool = False):
    """A tqdm bar over the runs on stderr; none when ``quiet`` or off a terminal."""
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, disable=True if quiet else None, leave=False)
