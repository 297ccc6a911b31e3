"""Closed-loop runs for the studies, each (configuration, variant) run once (``RunCache``), kept as the
small ``Record`` the figures and the report need rather than the full ``Result`` with every trace."""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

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


class RunCache:
    """Runs each (configuration, variant) once.

    Variants: ``plain`` — ``cosim.run(cfg)``; ``trunc-history`` — the truncated L2 loop
    (``control.method = l2-truncated``) driven by the sparsity history of the ℓ1 run of the same
    configuration; ``trunc-shadow`` — truncated L2 with s_k from an ℓ1 controller at the same state.
    """

    def __init__(self, progress=None):
        self.store: dict[tuple, Record] = {}
        self.progress = progress
        self.runs = 0

    def get(self, cfg: Config, variant: str = "plain") -> Record:
        from ..loop import run
        key = _key(cfg, variant)
        if key in self.store:
            return self.store[key]
        if variant == "plain":
            rec = record(run(cfg))
        elif variant == "trunc-history":
            l1 = self.get(cfg.replace(**{"control.method": "l1"}))
            rec = record(run(cfg.replace(**{"control.method": "l2-truncated", "control.truncation": "history"}),
                             truncation_schedule=list(l1.groups)))
        elif variant == "trunc-shadow":
            rec = record(run(cfg.replace(**{"control.method": "l2-truncated", "control.truncation": "shadow"})))
        else:
            raise ValueError(f"unknown run variant {variant!r}")
        self.runs += 1
        if self.progress is not None:
            self.progress.update(1)
        self.store[key] = rec
        return rec




def progress_bar(total: int | None, desc: str, quiet: bool = False):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, disable=quiet, leave=False)
