"""The ``cosim`` command's entry point: what can start before the command line's imports starts here.

``cosim run`` with a recording starts the recording's writer process first (``cosim.record.writer``),
so its rerun import overlaps the ≈ 0.3 s of imports and the preparation of the run in this process.
A guess that turns out wrong (the arguments fail to parse) costs an idle process, stopped when this one exits.

How the process ends is here too: with the command's exit status whatever an FMU's library does at exit
(``exit_after``), and with every process the command started reaped, multiprocessing's resource tracker
included (``end_resource_tracker``), so that none is left in the command's process group.
"""
from __future__ import annotations

import sys


def exit_after(code: int) -> None:
    """End the process with ``code``.  When this process loaded an FMU's native library, Python's own
    finalization is skipped after the exit handlers have run: such a library (an exporter's embedded Python,
    say) can run its static destructors after the interpreter is gone and crash at exit — seen as a
    segfault or heap corruption after an FMU refused a value — which would replace the exit status the
    command decided on.  It is skipped too when the command said it has nothing left for it
    (``cosim.cli.args.NOTHING_LEFT_TO_FINALISE``): then it would only free memory, a quarter of a second."""
    fmu = sys.modules.get("cosim.plant.fmu")       # not imported: no FMU was loaded
    args = sys.modules.get("cosim.cli.args")
    if (fmu is None or not fmu.NATIVE_LOADED) and not getattr(args, "NOTHING_LEFT_TO_FINALISE", False):
        sys.exit(code)
    import atexit
    import os
    atexit._run_exitfuncs()               # weakref finalizers, multiprocessing, temp files: as at a normal exit
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def console() -> None:
    """The ``cosim`` console script."""
    exit_after(main())


#: how long the command's exit waits for multiprocessing's resource tracker to end (it ends at once unless a
#: process the command did not wait for still holds its pipe)
TRACKER_EXIT_S = 5.0


def end_resource_tracker() -> None:
    """Reap multiprocessing's resource tracker at exit.  The first process a local pool or a LocalCluster spawns
    starts it, one per interpreter, and it ends only when the pipe this process holds to it closes: after this
    process, as an orphan left in the command's process group until init reaps it.  Registered before
    multiprocessing is imported, this runs after multiprocessing's own exit handler (last in, first out), which
    has released what the tracker watches; it closes the pipe and waits for the tracker, a bounded time."""
    import os
    import time
    util, tracking = sys.modules.get("multiprocessing.util"), sys.modules.get("multiprocessing.resource_tracker")
    if tracking is None or util is None or not util._exiting:    # no tracker, or its handler has not run yet
        return
    tracker = tracking._resource_tracker
    try:                                          # its lock, pipe and pid are private (CPython 3.11-3.13)
        with tracker._lock:
            fd, pid = tracker._fd, tracker._pid
            if fd is None or pid is None:
                return
            tracker._fd = tracker._pid = None
            os.close(fd)
    except AttributeError:                        # another Python's tracker: left as it was
        return
    deadline = time.monotonic() + TRACKER_EXIT_S
    try:
        while os.waitpid(pid, os.WNOHANG) == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.005)
    except ChildProcessError:                   # already reaped
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "multiprocessing.util" not in sys.modules:
        import atexit
        atexit.register(end_resource_tracker)
    if argv[:1] == ["run"] and not {"--no-rerun", "-h", "--help"} & set(argv):
        from .record.writer import prestart
        prestart()
    from .cli import main as cli_main
    return cli_main(argv)
