"""A recording written by a process of its own: ``ProcessSink`` has ``RerunSink``'s methods and ships each
call, pickled, down a pipe to ``python -m cosim.record.writer``, which imports rerun and applies them.

Why a process: the run's loop is one thread, and importing rerun (≈ 0.4 s) and encoding the batches into
arrow chunks cost about as much as the paper run itself; in a second process they overlap the loop on
another core instead of adding to it.  The run side never imports rerun.

What the run waits for: nothing while it runs, and at ``close`` only for the writer to apply what is still
in the pipe and close the file.  So the writer keeps its own critical path short (``main``): pandas is
kept out of it (``_NoPandas``: pyarrow imports pandas, ≈ 0.15–0.2 s with pyarrow.compute, the first time
``pa.array`` sees a numpy array, only to ask whether it is a pandas object, and the sink never hands it
one); the SDK's first-use costs are paid ahead (``warm_up``) only while no message waits; and once the file
is closed and the status line printed the process ends at once (``os._exit``), without the interpreter's
teardown of rerun, pyarrow and numpy (≈ 0.1–0.2 s that the run would wait for in ``close``).

Robustness: the writer closes the file (footer included) when the pipe ends for any reason — the run
finished, raised, or its process was killed — so the file holds every batch that was sent.  The pipe is
fed by a thread from a bounded queue: the loop never waits on the pipe unless the writer falls 64
batches behind (then it waits, rather than holding the run's whole history in memory).  A writer that
fails (disk full, bad path) is reported by ``close`` with its message; the run itself goes on.
"""
from __future__ import annotations

import atexit
import json
import os
import pickle
import queue
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

_QUEUE_BYTES = 32 << 20      # pickled batches waiting for the pipe (≈ 1600 paper periods) before the run waits
_START = "cosim-ncs recording writer"
_CALLS = frozenset({"signals", "scalars", "bars", "text", "point", "document", "medium", "flush"})
#: modules the writer means never to load (``_NoPandas``, ``cosim.record.columns``); its status says which it kept out
KEPT_OUT = ("pandas", "pyarrow.compute")


class RecordingError(RuntimeError):
    """The writer process could not write the recording."""


_spare: list[subprocess.Popen] = []


def _spawn() -> subprocess.Popen:
    from ..children import environment, python
    err = tempfile.TemporaryFile()          # not a pipe: a chatty writer must never block on it
    proc = subprocess.Popen(python("-m", "cosim.record.writer"), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=err, env=environment())
    proc.stderr_file = err                  # type: ignore[attr-defined]
    return proc


def prestart() -> None:
    """Start a writer process now (it imports rerun while the caller prepares its run); the next
    ``ProcessSink`` takes it.  Unused, it is stopped when the caller's process exits, having written nothing."""
    if not _spare:
        _spare.append(_spawn())


def _end_spares() -> None:
    """Kill and reap a writer that no run took (the arguments failed, the run ended before it recorded): left to
    see its pipe close, it would end after the caller, an orphan in the command's process group until init reaps
    it.  It holds no file yet, so killing it loses nothing."""
    while _spare:
        proc = _spare.pop()
        proc.kill()
        proc.wait()
        for stream in (proc.stdin, proc.stdout, proc.stderr_file):
            stream.close()


atexit.register(_end_spares)


def _frame(item: Any) -> tuple[list, int]:
    """One message as the pipe carries it, and its size in bytes: the sizes of its out-of-band buffers
    (pickled), the buffers' memory as it is (the arrays', not copied), then the pickle (protocol 5) that
    refers to them; ``_read_pipe`` reads it back."""
    buffers: list[pickle.PickleBuffer] = []
    data = pickle.dumps(item, protocol=5, buffer_callback=buffers.append)
    raw = [b.raw() for b in buffers]
    frame = [pickle.dumps([r.nbytes for r in raw], protocol=5), *raw, data]
    return frame, sum(len(part) for part in frame)


class ProcessSink:
    """``RerunSink``'s interface, executed in a writer process (see the module docstring).

    A call's arrays are not copied: each message is pickled with protocol 5, the arrays' memory out of
    band, and the pipe's thread writes that memory into the pipe as it is (``_frame``).  So a caller leaves
    the arrays it hands over unchanged (``Recorder`` hands over new ones every batch)."""

    def __init__(self, path: str | Path, head: dict[str, Any], recording_id: str, strict: bool = False,
                 application_id: str = "cosim-ncs") -> None:
        self.path = Path(path)
        self.proc = _spare.pop() if _spare and _spare[-1].poll() is None else _spawn()
        self._queue: queue.Queue = queue.Queue()
        self._queued = 0                                     # bytes in the queue
        self._room = threading.Condition()
        self._broken: str | None = None
        self._thread = threading.Thread(target=self._pump, name="recording-pipe", daemon=True)
        self._thread.start()
        self._status: dict[str, Any] = {}
        self._closed = self._ended = False
        self._put((_START, str(self.path), head, recording_id, bool(strict), application_id))

    # -- the pipe
    def _put(self, item: Any) -> None:
        if self._broken is not None:
            return
        frame, size = _frame(item)
        with self._room:
            self._room.wait_for(lambda: self._queued <= _QUEUE_BYTES or self._broken is not None)
            self._queued += size
        self._queue.put((frame, size))

    def _pump(self) -> None:
        pipe = self.proc.stdin
        while True:
            item = self._queue.get()
            if item is None:
                break
            frame, size = item
            if self._broken is None:
                try:
                    for part in frame:
                        pipe.write(part)
                    if self._queue.empty():          # nothing behind it: into the pipe now, not the buffer
                        pipe.flush()
                except (BrokenPipeError, OSError) as err:
                    self._broken = f"the writer process stopped reading ({err})"
            del frame, item                          # the arrays are the caller's again
            with self._room:
                self._queued -= size
                self._room.notify_all()
        try:
            pipe.close()
        except OSError:
            pass

    def _call(self, name: str, *args: Any, **kw: Any) -> None:
        self._put((name, args, kw))

    # -- RerunSink's interface: every call of ``_CALLS`` goes down the pipe as (name, args, kwargs)
    def __getattr__(self, name: str) -> Any:
        if name not in _CALLS or name == "flush":
            raise AttributeError(name)
        return lambda *args, **kw: self._call(name, *args, **kw)

    def flush(self, blocking: bool = False) -> None:
        self._call("flush", False)        # the writer streams on its own; waiting here would stall the loop

    def status(self) -> dict[str, Any]:
        return self._status

    def handed_over(self, timeout_s: float) -> bool:
        """Wait until every call made so far is in the pipe (what a SIGKILL of this process can no longer
        lose); False if that takes longer than ``timeout_s`` or the writer stopped reading."""
        with self._room:
            return self._room.wait_for(lambda: self._queued == 0 or self._broken is not None, timeout_s) \
                and self._broken is None

    def end(self) -> None:
        """End the pipe after what was sent: the writer then closes the file on its own.  Returns at once;
        ``close`` waits for it."""
        if not self._ended:
            self._ended = True
            self._queue.put(None)

    def close(self, timeout_s: float = 120.0) -> None:
        """End the pipe, wait for the writer to close the file; raises ``RecordingError`` if it failed."""
        if self._closed:
            return
        self._closed = True
        self.end()
        self._thread.join()
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        out = ""
        if self.proc.stdout:
            out = self.proc.stdout.read().decode(errors="replace")
            self.proc.stdout.close()
        err_file = self.proc.stderr_file
        err_file.seek(0)
        err = err_file.read().decode(errors="replace").strip()
        err_file.close()
        try:
            self._status = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        except (json.JSONDecodeError, IndexError):
            self._status = {}
        if self.proc.returncode != 0 or self._status.get("error") or self._broken:
            why = self._status.get("error") or (err.splitlines()[-1] if err else None) or self._broken \
                or f"exit code {self.proc.returncode}"
            raise RecordingError(f"recording {self.path}: the writer process failed: {why}")


def _read_pipe(stream, inbox: queue.Queue) -> None:
    """Unpickle the messages as they come (from the start, while rerun is still importing), so what the
    run sent is out of its process at once: a run killed right after sending loses nothing.  A message is
    the frame ``ProcessSink._put`` writes; the pipe ending between two frames is its end, within one a
    torn message (the run died mid-write)."""
    while True:
        try:
            sizes = pickle.load(stream)
        except EOFError:
            break
        except Exception as err:
            inbox.put(err)
            break
        try:
            buffers = [stream.read(n) for n in sizes]
            if any(len(b) < n for b, n in zip(buffers, sizes)):
                raise EOFError("the pipe ended inside a message's buffers")
            inbox.put(pickle.load(stream, buffers=buffers))
        except Exception as err:
            inbox.put(err)
            break
    inbox.put(None)


class _NoPandas:
    """A ``sys.meta_path`` finder that makes ``import pandas`` fail, for the writer process only.  pyarrow
    imports pandas on the first ``pa.array`` of a numpy array (its ``_PandasAPIShim``, to ask whether the
    array is a pandas object, taking ``ImportError`` as "no pandas"), and with pandas come pyarrow.compute
    and dateutil: ≈ 0.15–0.2 s on the writer's critical path, for nothing, as rerun itself never imports
    pandas and the sink hands it only numpy arrays, lists and arrow arrays."""

    @staticmethod
    def find_spec(name: str, path: Any = None, target: Any = None) -> None:
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"{name} is not loaded in the recording's writer process", name=name)
        return None


def main() -> int:
    """The writer process: build a ``RerunSink`` from the first message, apply every later one, close the
    file at the end of the pipe, print a JSON status line."""
    if "pandas" not in sys.modules:
        sys.meta_path.insert(0, _NoPandas)
    import numpy  # noqa: F401  (what the messages unpickle into: imported before the reader thread, as two
    #                           threads importing it at once deadlock on the module lock)
    inbox: queue.Queue = queue.Queue()
    threading.Thread(target=_read_pipe, args=(sys.stdin.buffer, inbox), daemon=True).start()
    sink, error, n = None, None, 0
    from .sink import RerunSink, warm_up    # rerun's import, before the start message: see ``prestart``
    if inbox.empty():                       # the run has not started recording yet: pay first uses now
        warm_up()
    try:
        head = inbox.get()
        if head is None:                    # a spare writer that was never used
            return 0
        if not (isinstance(head, tuple) and head and head[0] == _START):
            raise RecordingError("the first message is not a writer start")
        _, path, run_head, recording_id, strict, application_id = head
        sink = RerunSink(path, run_head, recording_id, strict=strict, application_id=application_id)
        while (msg := inbox.get()) is not None:
            if isinstance(msg, Exception):
                raise RecordingError(f"the pipe broke mid-message ({type(msg).__name__}); the file keeps what "
                                     "came before")
            name, args, kw = msg
            if name not in _CALLS:
                raise RecordingError(f"unknown call {name!r} on the pipe")
            getattr(sink, name)(*args, **kw)
            n += 1
    except Exception as err:          # report it, keep what was written
        error = f"{type(err).__name__}: {err}"
    finally:
        if sink is not None:
            try:
                sink.close()
            except Exception as err:
                error = error or f"closing the file: {type(err).__name__}: {err}"
    import resource
    use = resource.getrusage(resource.RUSAGE_SELF)
    status = {"calls": n, "cpu_s": use.ru_utime + use.ru_stime, "max_rss_kb": use.ru_maxrss,
              "kept_out": {m: m not in sys.modules for m in KEPT_OUT},
              **(sink.status() if sink else {}), **({"error": error} if error else {})}
    print(json.dumps(status), flush=True)
    return 1 if error else 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)        # the file is closed and the status printed: skip the teardown (module docstring)
