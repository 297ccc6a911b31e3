"""Model Exchange right-hand side and root function in C: ``me_rhs.c`` (built by ``cosim.cbuild``) is the
CVRhsFn / CVRootFn CVODE calls, through the FMU's own fmi2/fmi3 functions (the pointers fmpy resolved),
so an evaluation is the FMU's work and no Python: ≈ 0.3 µs an evaluation with CVODE's own work on the
built-in plant, against ≈ 10 µs through ctypes callbacks.  The calls and their order are those of the
Python callbacks (``MeMaster._point``); the master's stops (``at``, ``stop``: the point, y and
completedIntegratorStep) are one foreign call each as well.

``me_kernel(plant, mode)`` returns an ``MeKernel`` bound to the plant's ME instance, or None with the reason
(no compiler, a function the FMU's library does not export, ``plant.stepping = "python"``).
"""
from __future__ import annotations

import ctypes
import math
from ctypes import c_double, c_int, c_longlong, c_uint, c_void_p
from pathlib import Path

import numpy as np

from . import load_kernel

_SOURCE = Path(__file__).with_name("me_rhs.c")
#: the C kernel's ``call`` codes → the FMI function (FMI 2.0, FMI 3.0)
CALLS = {0: ("fmi2SetTime", "fmi3SetTime"), 1: ("fmi2SetContinuousStates", "fmi3SetContinuousStates"),
         2: ("fmi2SetReal", "fmi3SetFloat64"), 3: ("fmi2GetDerivatives", "fmi3GetContinuousStateDerivatives"),
         4: ("fmi2GetEventIndicators", "fmi3GetEventIndicators"), 5: ("fmi2GetReal", "fmi3GetFloat64"),
         6: ("fmi2CompletedIntegratorStep", "fmi3CompletedIntegratorStep")}


class MeData(ctypes.Structure):
    """``cosim_me`` of me_rhs.c, field for field."""
    _fields_ = [("c", c_void_p), ("set_time", c_void_p), ("set_x", c_void_p), ("set_u", c_void_p),
                ("get_dx", c_void_p), ("get_z", c_void_p), ("get_y", c_void_p), ("completed", c_void_p),
                ("data", c_void_p), ("n", c_longlong), ("nz", c_longlong), ("fmi3", c_int), ("vr_u", c_uint),
                ("vr_y", c_uint), ("kind", c_int), ("m", c_int),
                ("value", c_double), ("slope", c_double), ("start", c_double), ("c0", c_double),
                ("w1", c_double), ("ca", c_void_p), ("cb", c_void_p), ("y", c_double), ("enter", c_int),
                ("terminate", c_int), ("status", c_int), ("call", c_int),
                ("rhs_evals", c_longlong), ("root_evals", c_longlong)]


def _declare(lib) -> None:
    p = c_void_p
    lib.cosim_me_at.argtypes, lib.cosim_me_at.restype = [p, c_double, p], c_int
    lib.cosim_me_stop.argtypes, lib.cosim_me_stop.restype = [p, c_double, p, c_int], c_int
    lib.cosim_me_input.argtypes, lib.cosim_me_input.restype = [p, c_double], c_double
    lib.cosim_me_f.argtypes, lib.cosim_me_f.restype = [p, c_double, p, p, c_int, c_int], c_int
    lib.cosim_me_knots.argtypes = [p, c_int, c_int, c_double, c_double, p, p, p, p, p, p, c_double, c_double,
                                   p, p, p, p, p, c_int, p, p]
    lib.cosim_me_knots.restype = c_int


def _nvector_data() -> int:
    from fmpy.sundials.libraries import sundials_nvecserial
    return ctypes.cast(sundials_nvecserial.N_VGetArrayPointer_Serial, c_void_p).value


class MeKernel:
    """The C callbacks of one ME instance: ``rhs``/``roots`` (addresses for CVodeInit / CVodeRootInit),
    ``user_data`` (the ``MeData``), the knot interval's input (``hold``, ``fourier``), and the master's
    ``at`` and ``stop`` (``completed``: the FMU needs completedIntegratorStep)."""

    def __init__(self, lib, fmu, fmi3: bool, n: int, nz: int, vr_u: int, vr_y: int, completed: bool):
        v = 1 if fmi3 else 0
        fns = [ctypes.cast(getattr(fmu.dll, CALLS[i][v]), c_void_p).value for i in range(6)]
        step = ctypes.cast(getattr(fmu.dll, CALLS[6][v]), c_void_p).value if completed else None
        self.lib, self.fmi3 = lib, fmi3
        self.d = MeData(c=fmu.component, set_time=fns[0], set_x=fns[1], set_u=fns[2], get_dx=fns[3],
                        get_z=fns[4], get_y=fns[5], completed=step, data=_nvector_data(), n=n, nz=nz,
                        fmi3=int(fmi3), vr_u=vr_u, vr_y=vr_y)
        self.user_data = ctypes.addressof(self.d)
        self._ptr = ctypes.byref(self.d)
        self.rhs = ctypes.cast(lib.cosim_me_rhs, c_void_p).value
        self.roots = ctypes.cast(lib.cosim_me_roots, c_void_p).value
        self._arrays = None        # the ideal DAC's coefficients, kept alive while C reads them
        self._at, self._stop, self._f = lib.cosim_me_at, lib.cosim_me_stop, lib.cosim_me_f

    def hold(self, value: float, slope: float, start: float) -> None:
        """u(t) = value + slope (t − start): a ZOH / FOH knot interval."""
        d = self.d
        d.kind, d.value, d.slope, d.start = 0, value, slope, start

    def fourier(self, coefficients: tuple, start: float) -> None:
        """u(t) = c0 + Σ_m ca[m] cos(m w1 s) + cb[m] sin(m w1 s), s = t − start: the ideal DAC (``fourier_of``)."""
        c0, w1, ca, cb = coefficients
        d = self.d
        self._arrays = (ca, cb)
        d.kind, d.m, d.c0, d.w1, d.start = 1, len(ca), c0, w1, start
        d.ca, d.cb = ca.ctypes.data, cb.ctypes.data

    def input(self, t: float) -> float:
        return self.lib.cosim_me_input(self._ptr, t)

    def at(self, t: float, y) -> None:
        """The FMU at (t, x of the N_Vector ``y``, u(t)); an FMI failure raises fmpy's FMICallException."""
        if self._at(self._ptr, t, y):
            raise self.failure()

    def stop(self, t: float, y, want_y: bool) -> tuple[float, bool, bool]:
        """At a stop of the integration: the FMU at (t, x, u(t)), its output (``want_y``) and
        completedIntegratorStep's (enterEventMode, terminateSimulation)."""
        if self._stop(self._ptr, t, y, want_y):
            raise self.failure()
        d = self.d
        return d.y, bool(d.enter), bool(d.terminate)

    def f(self, t: float, x: int, dx: int, want_y: bool = False, completed: bool = False) -> None:
        """dx = f(t, x, u(t)), ``x`` and ``dx`` the addresses of n doubles; with ``want_y`` the output
        (``self.d.y``), with ``completed`` completedIntegratorStep's requests (``self.d.enter``/``terminate``)."""
        if self._f(self._ptr, t, x, dx, want_y, completed):
            raise self.failure()

    def failure(self):
        """The FMI failure the C code saw last (fmpy's FMICallException, as the Python callbacks raise)."""
        from fmpy.fmi1 import FMICallException
        d = self.d
        return FMICallException(CALLS[d.call][1 if self.fmi3 else 0], d.status)


def fourier_of(dac, theta_real: np.ndarray) -> tuple:
    """(c0, w1, ca, cb) of the ideal DAC's u(t) = c0 + Σ_m ca[m] cos(m w1 t) + cb[m] sin(m w1 t), w1 = 2π/T:
    the terms of ``Dac.evaluator``."""
    T = dac.basis.period
    theta = np.asarray(theta_real, dtype=float)
    s = math.sqrt(2.0 / T)
    w1 = 2.0 * math.pi / T if dac.basis.harmonics else 0.0        # = Basis.omegas[1]
    return (float(theta[0]) / math.sqrt(T), w1, np.ascontiguousarray(theta[1::2] * s),
            np.ascontiguousarray(theta[2::2] * s))


def kernel_library():
    """(the compiled me_rhs.c, None) or (None, why it is unavailable)."""
    return load_kernel(_SOURCE, _declare)


def me_kernel(plant, n: int, nz: int, mode: str = "auto") -> tuple[MeKernel | None, str]:
    """(the C callbacks for ``plant``'s ME instance, or None; how the right-hand side is evaluated, and why)."""
    if mode == "python":
        return None, "Python (plant.stepping = 'python')"
    lib, reason = kernel_library()
    if lib is None:
        return None, f"Python (the C right-hand side is unavailable: {reason})"
    try:
        _nvector_data()
    except AttributeError as exc:
        return None, f"Python (fmpy's SUNDIALS lacks {exc})"
    try:
        k = MeKernel(lib, plant.fmu, plant.fmi3, n, nz, plant.u_var.valueReference, plant.y_var.valueReference,
                     plant.needs_completed_step)
    except AttributeError as exc:    # the FMU's library does not export a function the kernel calls
        return None, f"Python (the FMU's library lacks {exc})"
    return k, "C (cosim/plant/native/me_rhs.c)"
