"""Co-Simulation periods stepped in C: ``cs_period.c`` (built by ``cosim.cbuild``) calls the FMU's own
fmi2SetReal / fmi2SetRealInputDerivatives / fmi2DoStep / fmi2GetReal (or the FMI 3.0 Float64 ones) for all
L steps of a period in one foreign call, instead of four ctypes calls through fmpy's status wrapper per
step.  The calls, their order and their arguments are those of the Python path (``cosim.plant.fmu_cs``),
so the outputs are the same to the bit.

``stepper(plant)`` returns a ``CsStepper`` bound to the plant's FMU instance, or None with the reason
(no compiler, a function the library does not export, ``plant.stepping = "python"``).  The Model Exchange
right-hand side in C is ``cosim.plant.native.me``; both kernels are built and loaded by ``load_kernel``.
"""
from __future__ import annotations

import ctypes
import subprocess
import threading
from pathlib import Path

import numpy as np

from ...cbuild import BuildError, build_shared

_SOURCE = Path(__file__).with_name("cs_period.c")
_lock = threading.Lock()
_kernels: dict[Path, tuple[ctypes.CDLL | None, str | None]] = {}


def load_kernel(source: Path, declare) -> tuple[ctypes.CDLL | None, str | None]:
    """(the library built from ``source`` with ``declare(lib)`` applied, None) or (None, why not), cached
    per process: a kernel is compiled and loaded once, and a failure is not retried."""
    with _lock:
        if source not in _kernels:
            try:
                lib = ctypes.CDLL(str(build_shared(source)))
                declare(lib)
            except BuildError as exc:
                _kernels[source] = None, str(exc)
            except (OSError, AttributeError, subprocess.SubprocessError) as exc:
                _kernels[source] = None, f"{type(exc).__name__}: {exc}"
            else:
                _kernels[source] = lib, None
        return _kernels[source]


def _declare_cs(lib) -> None:
    p, i, u, d, ll = ctypes.c_void_p, ctypes.c_int, ctypes.c_uint, ctypes.c_double, ctypes.c_longlong
    lib.cosim_cs2_period.argtypes = [p, p, p, p, p, u, u, i, ll, d, p, p, i, p, p, p]
    lib.cosim_cs3_period.argtypes = [p, p, p, p, u, u, i, ll, d, p, p, p, p]
    lib.cosim_cs2_period.restype = lib.cosim_cs3_period.restype = i


_reason: str | None = None


def _load():
    global _reason
    lib, _reason = load_kernel(_SOURCE, _declare_cs)
    return lib


def unavailable_reason() -> str | None:
    _load()
    return _reason


class StepFailure(Exception):
    """An FMI call in the C loop returned a status above warning: (FMI function, status, step)."""

    def __init__(self, function: str, status: int, step: int):
        super().__init__(function, status, step)
        self.function, self.status, self.step = function, status, step


class CsStepper:
    """One period of one FMU instance in C; ``period(k, values, slopes, foh)`` → y on the L + 1 points."""

    def __init__(self, lib, fmu, fmi3: bool, vr_u: int, vr_y: int):
        names = (("fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep") if fmi3 else
                 ("fmi2SetReal", "fmi2GetReal", "fmi2SetRealInputDerivatives", "fmi2DoStep"))
        self.names = names
        self.fns = [ctypes.cast(getattr(fmu.dll, n), ctypes.c_void_p) for n in names]
        self.fmi3, self.c = fmi3, fmu.component
        self.vr_u, self.vr_y = vr_u, vr_y
        self.kernel = lib.cosim_cs3_period if fmi3 else lib.cosim_cs2_period
        self._step, self._call = ctypes.c_int(), ctypes.c_int()

    def period(self, k: int, L: int, tau: float, values: np.ndarray, slopes: np.ndarray, foh: bool) -> np.ndarray:
        y = np.empty(L + 1)
        values = np.ascontiguousarray(values, dtype=float)
        step, call = ctypes.byref(self._step), ctypes.byref(self._call)
        if self.fmi3:
            status = self.kernel(self.c, *self.fns, self.vr_u, self.vr_y, L, k * L, tau, values.ctypes.data,
                                 y.ctypes.data, step, call)
        else:
            slopes = np.ascontiguousarray(slopes, dtype=float)
            status = self.kernel(self.c, *self.fns, self.vr_u, self.vr_y, L, k * L, tau, values.ctypes.data,
                                 slopes.ctypes.data, int(foh), y.ctypes.data, step, call)
        if status:
            which = self._call.value
            function = {0: self.names[0], 1: "fmi2SetRealInputDerivatives", 2: self.names[-1],
                        3: self.names[1]}[which]
            raise StepFailure(function, status, self._step.value)
        return y


def stepper(plant, mode: str = "auto") -> tuple[CsStepper | None, str]:
    """(the C stepper for ``plant``'s CS instance, or None; how its periods are stepped, and why)."""
    if mode == "python":
        return None, "Python (plant.stepping = 'python')"
    lib = _load()
    if lib is None:
        return None, f"Python (the C stepping kernel is unavailable: {_reason})"
    try:
        s = CsStepper(lib, plant.fmu, plant.fmi3, plant.u_var.valueReference, plant.y_var.valueReference)
    except AttributeError as exc:    # the FMU's library does not export a function the kernel calls
        return None, f"Python (the FMU's library lacks {exc})"
    return s, "C (cosim/plant/native/cs_period.c)"
