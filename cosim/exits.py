"""A command's exit status from its runs' verdicts: the one table ``cosim run``, ``hil`` and ``fleet`` end with,
their ``--help`` prints and the README states.  Free of numpy, so ``--help`` does not wait for it."""
from __future__ import annotations

#: the worst first: a command's exit status is that of the worst verdict among its runs (``exit_status``)
SEVERITY = ("interrupted", "failed", "unstable", "degraded", "poor", "ok")
#: exit status by verdict; 2 is a configuration or usage error and 3 an internal error, for every command
EXIT_CODES = {"ok": 0, "failed": 1, "poor": 4, "unstable": 5, "degraded": 6, "interrupted": 130}
EXIT_HELP = ("exit status: 0 ok, 4 poor, 5 unstable, 6 degraded, 1 failed, 130 interrupted (the worst verdict of "
             "the command's runs); 2 a configuration or usage error, 3 an internal error")


def exit_status(verdicts) -> int:
    """The exit status of a command whose runs ended with ``verdicts`` (EXIT_CODES of the worst)."""
    verdicts = list(verdicts) or ["failed"]
    worst = min(verdicts, key=lambda v: SEVERITY.index(v) if v in SEVERITY else 1)
    return EXIT_CODES.get(worst, 1)
