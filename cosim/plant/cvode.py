"""CVODE (SUNDIALS 7: variable-order BDF, dense Newton solver, root finding) through the ctypes bindings
that ship with fmpy, for the Model Exchange master loop of ``cosim.plant.fmu_me``.

The caller's right-hand side and root functions read and write the solver's vectors through raw
``double*`` pointers, so one evaluation is the FMU's own calls and nothing else.  ``advance(tout, tstop)``
integrates towards ``tout`` without ever stepping past ``tstop`` (``CVodeSetStopTime``): the master puts
``tstop`` at the next point where the input or the model may jump (a DAC knot, a time event), so no
step crosses a kink.  Roots of the event indicators are located by CVODE (the Illinois
algorithm, Hindmarsh et al. 2005, "SUNDIALS", ACM TOMS 31(3) §2.1).  ``restart(t, x)`` begins a new
integration (after an event or a jump: the multistep history does not survive either) with
``CVodeReInit``, which keeps the memory, vectors and linear solver.

The right-hand side and root functions are either Python callables (through ctypes callbacks, ≈ 10 µs an
evaluation) or, given ``native`` (``cosim.plant.native.me.MeKernel``), C functions handed to
``CVodeInit`` / ``CVodeRootInit`` as addresses with their ``user_data``: then no evaluation enters
Python, and an FMI failure they record is raised as fmpy's ``FMICallException`` when CVODE gives up.
"""
from __future__ import annotations

from ctypes import byref, c_char_p, c_double, c_int, c_void_p
from typing import Callable

import numpy as np

#: CVODE's return flag for a root of the event indicators
_ROOT_RETURN = 2
#: fmi2Discard = fmi3Discard: the FMU cannot evaluate here, the solver should try a smaller step
DISCARD = 2


class CvodeError(RuntimeError):
    """CVODE failed: ``flag`` is its return code, ``message`` what its error handler reported."""

    def __init__(self, flag: int, t: float, message: str):
        self.flag, self.t = flag, t
        what = {-1: "took the maximum number of internal steps (plant.max_steps) without reaching the next "
                    "stop: the model is very stiff, explodes, or chatters",
                -3: "could not meet the error test: the model is discontinuous without event indicators, "
                    "or explodes",
                -4: "the Newton iteration did not converge (stiff or exploding model)"}.get(flag, message)
        super().__init__(f"CVODE flag {flag} at t = {t:.6g}: {what}")


def _bindings():
    from fmpy.sundials import cvode, cvode_ls, nvector_serial, sunlinsol_dense, sunmatrix_dense
    from fmpy.sundials.libraries import sundials_core, sundials_cvode
    from fmpy.sundials.sundials_context import SUNContext_Create, SUNContext_PushErrHandler
    from fmpy.sundials.sundials_types import SUNContext, SUNErrHandlerFn
    set_stop = sundials_cvode.CVodeSetStopTime
    set_stop.argtypes, set_stop.restype = [c_void_p, c_double], c_int
    extra = {}    # what fmpy does not bind
    for name, argtypes in (("CVodeSetUserData", [c_void_p, c_void_p]), ("CVodeSetInitStep", [c_void_p, c_double]),
                           ("CVodeGetActualInitStep", [c_void_p, c_void_p])):
        fn = getattr(sundials_cvode, name)
        fn.argtypes, fn.restype = argtypes, c_int
        extra[name] = fn
    clear = sundials_core.SUNContext_ClearErrHandlers
    clear.argtypes, clear.restype = [c_void_p], c_int
    free = {}     # what CVodeFree does not free: the vectors, matrix, linear solver and context
    for name, restype in (("N_VDestroy", None), ("SUNMatDestroy", None), ("SUNLinSolFree", c_int),
                          ("SUNContext_Free", c_int)):
        fn = getattr(sundials_core, name)
        fn.argtypes, fn.restype = [c_void_p], restype
        free[name] = fn
    logger = {}   # SUNDIALS 7 prints warnings (e.g. "t + h = t on the next step") through its logger, not the handler
    for name, argtypes in (("SUNContext_GetLogger", [c_void_p, c_void_p]),
                           ("SUNLogger_SetWarningFilename", [c_void_p, c_char_p]), ("SUNLogger_Flush", [c_void_p, c_int])):
        fn = getattr(sundials_core, name)
        fn.argtypes, fn.restype = argtypes, c_int
        logger[name] = fn
    return dict(cv=cvode, ls=cvode_ls, nv=nvector_serial, lsd=sunlinsol_dense, md=sunmatrix_dense,
                set_stop=set_stop, extra=extra, clear_err=clear, free=free, ctx_create=SUNContext_Create, push_err=SUNContext_PushErrHandler,
                SUNContext=SUNContext, err_fn=SUNErrHandlerFn, logger=logger)


#: SUN_LOGLEVEL_ALL, for SUNLogger_Flush
_LOG_ALL = -1


def _remove(path: str) -> None:
    import os
    try:
        os.unlink(path)
    except OSError:
        pass


def warning_kind(line: str) -> str:
    """A SUNDIALS warning line without its numbers and place, to count warnings by kind."""
    import re
    text = line.rsplit("]", 1)[-1].strip()
    return re.sub(r"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?", "#", text)


class Cvode:
    """One CVODE integrator of ``n`` states (n = 0: a dummy state, for FMUs without continuous states) with
    ``nz`` root functions; ``method`` 'bdf' (orders 1–5, for stiff models) or 'adams' (orders 1–12,
    fewer evaluations on non-stiff ones).

    ``rhs(t, x, dx)`` and ``roots(t, x, z)`` receive ``double*`` pointers (n, n and nz long); with
    ``native`` (addresses ``rhs``, ``roots``, ``user_data``, the record ``d`` and ``failure()``) they are unused."""

    def __init__(self, n: int, nz: int, rhs: Callable | None, roots: Callable | None, rtol: float, atol: float,
                 max_steps: int = 100_000, method: str = "bdf", native=None):
        b = _bindings()
        cv, nv = b["cv"], b["nv"]
        self._b = b
        self.n, self.nz, self.discrete = max(n, 1), nz, n == 0
        self.errors: list[str] = []
        self.ctx = b["SUNContext"]()
        if b["ctx_create"](0, byref(self.ctx)) != 0:   # SUN_COMM_NULL
            raise CvodeError(-99, 0.0, "SUNContext_Create failed")
        self._err = b["err_fn"](self._on_error)
        b["clear_err"](self.ctx)      # SUNDIALS' own handler prints to stderr; ours keeps the message for FmuError
        b["push_err"](self.ctx, self._err, None)
        # warnings go to a file of this integrator, read and counted at close (``warnings``), never to stderr
        import os
        import tempfile
        import weakref
        fd, self._warn_path = tempfile.mkstemp(prefix="cosim-cvode-", suffix=".log")
        os.close(fd)
        self._remove_log = weakref.finalize(self, _remove, self._warn_path)   # also if never closed
        self._logger = c_void_p()
        b["logger"]["SUNContext_GetLogger"](self.ctx, byref(self._logger))
        b["logger"]["SUNLogger_SetWarningFilename"](self._logger, self._warn_path.encode())
        self.warnings: list[str] = []
        self.y = nv.N_VNew_Serial(self.n, self.ctx)
        self.x = np.ctypeslib.as_array(nv.NV_DATA_S(self.y), (self.n,))
        abstol = nv.N_VNew_Serial(self.n, self.ctx)
        np.ctypeslib.as_array(nv.NV_DATA_S(abstol), (self.n,))[:] = atol
        data = nv.NV_DATA_S
        if self.discrete:
            def f(t, y, ydot, _):
                data(ydot)[0] = 0.0
                return 0
        else:
            def f(t, y, ydot, _):
                try:
                    rhs(t, data(y), data(ydot))
                except Exception as e:  # noqa: BLE001 - an FMI failure in a callback stops CVODE, not Python
                    self.callback_error = e
                    return 1 if getattr(e, "status", None) == DISCARD else -1    # discard: a smaller step
                return 0

        def g(t, y, gout, _):
            try:
                roots(t, data(y), gout)
            except Exception as e:  # noqa: BLE001
                self.callback_error = e
                return -1
            return 0
        self.callback_error: Exception | None = None
        self.native = native
        if native is None:
            self._f, self._g = cv.CVRhsFn(f), cv.CVRootFn(g)
        else:        # C functions: their addresses as the CFUNCTYPE types CVodeInit / CVodeRootInit take
            self._f, self._g = cv.CVRhsFn(native.rhs), cv.CVRootFn(native.roots)
        self.mem = cv.CVodeCreate(cv.CV_ADAMS if method == "adams" else cv.CV_BDF, self.ctx)
        self._check(cv.CVodeInit(self.mem, self._f, 0.0, self.y), 0.0)
        if native is not None:
            self._check(b["extra"]["CVodeSetUserData"](self.mem, native.user_data), 0.0)
        self._check(cv.CVodeSVtolerances(self.mem, rtol, abstol), 0.0)
        if nz and (roots is not None or native is not None):
            self._check(cv.CVodeRootInit(self.mem, nz, self._g), 0.0)
            cv.CVodeSetNoInactiveRootWarn(self.mem)
        self.A = b["md"].SUNDenseMatrix(self.n, self.n, self.ctx)
        self.LS = b["lsd"].SUNLinSol_Dense(self.y, self.A, self.ctx)
        self._check(b["ls"].CVodeSetLinearSolver(self.mem, self.LS, self.A), 0.0)
        self._check(cv.CVodeSetMaxNumSteps(self.mem, max_steps), 0.0)
        self.root_info = (c_int * max(nz, 1))()
        self._tret = c_double()
        self._abstol = abstol
        # the per-knot calls, bound once
        self._cvode, self._reinit, self._set_stop = cv.CVode, cv.CVodeReInit, b["set_stop"]
        self._set_h0, self._get_h0 = b["extra"]["CVodeSetInitStep"], b["extra"]["CVodeGetActualInitStep"]
        self._normal, self._tret_ref = cv.CV_NORMAL, byref(self._tret)
        self._h0 = c_double()
        self._h0_ref = byref(self._h0)

    def _on_error(self, line, func, file, msg, code, data, ctx):
        self.errors.append((func or b"").decode() + ": " + (msg or b"").decode())

    def _check(self, flag: int, t: float) -> int:
        """``flag``, or raise: an FMI failure of the callbacks in this CVODE call (also a discard CVODE
        could not step around: it shrinks the step to nothing, then runs out of steps), else ``CvodeError``."""
        if flag < 0:
            err, self.callback_error = self.callback_error, None
            if self.native is not None and self.native.d.status > 1:    # an FMI failure in the C callbacks
                err = self.native.failure()
            if err is not None:
                raise err
            raise CvodeError(flag, t, self.errors[-1] if self.errors else "")
        return flag

    def restart(self, t: float, x: np.ndarray | None = None, keep_step: bool = False) -> None:
        """A new integration from (t, x): after an event, a jump of the input, or states set from outside.

        ``keep_step``: try first the step the last integration tried first (``CVodeGetActualInitStep``;
        at a knot of the input the dynamics go on alike) instead of CVODE's estimate, which costs up to
        five evaluations of the right-hand side.  The error test still governs every step: a first step
        too large is rejected and shrunk, one too small grows by up to 10⁴ at the next step.  (The last
        integration's *last* step does not serve: taken at order up to 5, it fails order 1's error test.)"""
        if x is not None and not self.discrete:
            self.x[:] = x
        h0 = 0.0      # 0: CVODE estimates
        if keep_step:
            self._get_h0(self.mem, self._h0_ref)
            h0 = self._h0.value
            if h0 < 64 * 2.220446049250313e-16 * max(1.0, abs(t)):
                h0 = 0.0  # a first step that t + h = t would swallow is not carried over: CVODE estimates anew
        self._set_h0(self.mem, h0)
        flag = self._reinit(self.mem, t, self.y)
        if flag < 0:
            self._check(flag, t)

    def advance(self, tout: float, tstop: float) -> tuple[float, np.ndarray | None]:
        """Integrate to ``tout`` (≤ ``tstop``, never past it); (t reached, the indicators that crossed or None).
        ``self.x`` holds the state at the returned t."""
        flag = self._set_stop(self.mem, tstop)
        if flag < 0:
            self._check(flag, tout)
        self.callback_error = None        # a discard CVODE recovered from in an earlier call is no failure
        if self.native is not None:
            self.native.d.status = 0
        flag = self._cvode(self.mem, tout, self.y, self._tret_ref, self._normal)
        if flag < 0:
            self._check(flag, tout)
        if flag == _ROOT_RETURN:
            self._check(self._b["cv"].CVodeGetRootInfo(self.mem, self.root_info), tout)
            return self._tret.value, np.ctypeslib.as_array(self.root_info)[: self.nz].copy()
        return self._tret.value, None

    def close(self) -> list[str]:
        """Free the integrator; returns the warnings SUNDIALS logged (also in ``self.warnings``)."""
        if getattr(self, "mem", None) is not None:
            self._read_warnings()
            free = self._b["free"]
            self._b["cv"].CVodeFree(byref(c_void_p(self.mem)))
            free["SUNLinSolFree"](self.LS)
            free["SUNMatDestroy"](self.A)
            free["N_VDestroy"](self.y)
            free["N_VDestroy"](self._abstol)
            free["SUNContext_Free"](byref(self.ctx))
            self.mem = None
        return getattr(self, "warnings", [])

    def _read_warnings(self) -> None:
        self._b["logger"]["SUNLogger_Flush"](self._logger, _LOG_ALL)
        try:
            with open(self._warn_path, errors="replace") as f:
                self.warnings = [line.rstrip("\n") for line in f if line.strip()]
        except OSError:
            self.warnings = []
        finally:
            self._remove_log()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

