"""The ways an FMU plant fails: ``FmuSetupError`` before the run (the FMU cannot be used as configured),
``FmuError`` during it (an FMI call returned an error status), ``UnfitModelError`` (the identified model is
unfit to control with) and ``FmuBuildError`` (the project's own FMU could not be built).  Free of numpy: the
command line catches them all."""
from __future__ import annotations

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


def status_name(s) -> str:
    return STATUS[s] if isinstance(s, int) and 0 <= s < len(STATUS) else str(s)


class FmuError(RuntimeError):
    """An FMU call failed; carries the FMI function, status, period and the FMU's log lines."""

    def __init__(self, function: str, status: str, k: int | None, log: list[str], hint: str = ""):
        self.function, self.status, self.k, self.log, self.hint = function, status, k, list(log), hint
        where = f" at period k={k}" if k is not None else ""
        lines = "".join(f"\n  FMU log: {line}" for line in self.log[-10:]) or "\n  (the FMU logged nothing)"
        super().__init__(f"{function} returned {status}{where}{lines}" + (f"\n  hint: {hint}" if hint else ""))


class FmuSetupError(ValueError):
    """The FMU cannot be used as configured (missing variable, no binary, no states, ...)."""


class UnfitModelError(RuntimeError):
    """The model identified from the FMU is unfit to control with (``cosim.plant.model_checks``)."""


class FmuBuildError(RuntimeError):
    """The FMU could not be built (no compiler, compiler error, bad arguments)."""
