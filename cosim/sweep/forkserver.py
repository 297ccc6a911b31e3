"""multiprocessing's forkserver for a LocalCluster's worker processes: one interpreter that has imported
distributed and cosim's point modules, forked for each worker (``start_forkserver``), stopped with them."""
from __future__ import annotations

import os

#: what a worker process spawned by a Nanny gets from it before it starts (``distributed.nanny.pre-spawn-environ``'s
#: defaults and the hash seed it fixes); one forked from the forkserver has them from the forkserver's start
PRE_SPAWN_ENV = {"MALLOC_TRIM_THRESHOLD_": "65536", "PYTHONHASHSEED": "6640"}


def start_forkserver() -> bool:
    """Start multiprocessing's forkserver (one per interpreter) for a LocalCluster's worker processes, when this
    platform has one; False if not (they are then spawned).  The server is a fresh interpreter that imports
    distributed and ``POINT_MODULES`` once, with one BLAS thread, alongside this process; each worker is then a
    fork of it, so it neither imports them again (≈ 0.5 s a worker, two at once on two cores) nor finalises an
    interpreter at its end (a fork ends with ``os._exit``).  Call it on the main thread: the server starts with
    Ctrl-C ignored, as its forks do (the Nanny's spawned workers inherit the same).  Stopped by ``DaskEngine.close``
    once its workers are gone, else at exit (``stop_forkserver``)."""
    import multiprocessing
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    import atexit
    from multiprocessing import forkserver

    from .worker import POINT_MODULES, THREAD_VARIABLES, sigint_ignored
    if getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None) is not None:
        return True                          # started already (if it died since, a worker's start restarts it)
    multiprocessing.get_context("forkserver").set_forkserver_preload(["distributed", *POINT_MODULES])
    from ..children import python_path                   # the server imports this cosim whatever its sys.path
    env = {**THREAD_VARIABLES, **{k: os.environ.get(k, v) for k, v in PRE_SPAWN_ENV.items()},
           "PYTHONPATH": python_path()}
    saved = {k: os.environ.get(k) for k in env}
    with sigint_ignored():
        os.environ.update(env)
        try:
            forkserver.ensure_running()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    if not _forkserver_atexit:           # after the command's end_resource_tracker: runs before it
        atexit.register(stop_forkserver)
        _forkserver_atexit.append(True)
    return True


_forkserver_atexit: list[bool] = []


def stop_forkserver() -> None:
    """Stop the forkserver, if one runs (its workers gone): it would otherwise end only after this process, and
    stay in the command's process group a moment (holding the resource tracker's pipe).  At once, even while it
    is still importing its modules."""
    import signal
    import sys
    forkserver = sys.modules.get("multiprocessing.forkserver")
    server = getattr(forkserver, "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        server._stop()                   # closes its pipe and reaps it (private: CPython 3.8-3.13)
    except (AttributeError, OSError):
        pass
