"""What both engines share (``cosim.sweep.engine`` describes the interface): ``Engine``, its errors, the local
cores and the check of an engine's arguments."""
from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator

#: tasks in flight per worker (keeps every worker busy while results travel back)
WINDOW_PER_WORKER = 2


class EngineError(RuntimeError):
    """The engine cannot start or be reached (a setup problem, said before any point runs)."""


class WorkerDied(RuntimeError):
    """The worker process died while running the item (a crash in native code, or it was killed)."""


def local_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


class Engine:
    """``map`` / ``run`` over worker processes (see the module docstring)."""

    name = "engine"
    workers = 1
    shares_files = True

    @property
    def window(self) -> int:
        return max(1, WINDOW_PER_WORKER * self.workers)

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any],
            on_error: Callable[[Any, BaseException], Any] | None = None) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any],
            on_error: Callable[[Any, BaseException], Any] | None = None) -> list[Any]:
        """``fn`` over ``items``, the results in the items' order."""
        items = list(items)
        out: list[Any] = [None] * len(items)
        for i, value in self.map(fn, items, on_error):
            out[i] = value
        return out

    def share(self, data: bytes) -> Any:
        """A handle for ``data`` to put in items: the bytes themselves, or an object whose ``data()`` returns
        them in the worker."""
        return data

    def close(self, abort: bool = False) -> None:
        pass

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(abort=exc_type is not None)

    @staticmethod
    def _failed(on_error, item, error: BaseException):
        if on_error is None:
            raise error
        return on_error(item, error)


def check_choice(dask: str | None = None, workers: int | None = None) -> None:
    """The engine's arguments, checked before anything starts (``EngineError``)."""
    if workers is not None and workers < 1:
        raise EngineError(f"--workers {workers}: need at least one worker")
    if dask not in (None, "local"):
        if workers is not None:
            raise EngineError("--workers applies to the local pool and --dask local; an existing Dask cluster has "
                              "the workers it has")
        if "://" not in dask:
            raise EngineError(f"--dask {dask!r}: expected a scheduler address such as tcp://127.0.0.1:8786, or local")
