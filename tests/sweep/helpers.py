"""What the sweep tests share: specs written to files, FMUs that fail in the two ways a real one does (not an
FMU at all; a binary that aborts the process), tables read back, and functions for the engines' workers
(importable by reference in a spawned process or on a Dask worker)."""
from __future__ import annotations

import os
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SPEC_12 = """
name = "twelve"
[base]
config = "paper"
set = {"plant.model" = "exact", "sim.periods" = 20}

[axes]
"control.mu" = {logspace = [1e-3, 1e-2, 3]}
"sim.seed" = {range = [1, 2]}

[[zip]]
"channel.value_coding" = ["float32", "uniform"]
"channel.value_bits" = [12, 8]
"""
AXES_12 = ["control.mu", "sim.seed", "channel.value_coding", "channel.value_bits"]

#: the FMI 2.0 functions a binary exports (fmpy looks each one up)
FMI2_FUNCTIONS = """GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance SetupExperiment
EnterInitializationMode ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean GetString SetReal
SetInteger SetBoolean SetString GetFMUstate SetFMUstate FreeFMUstate SerializedFMUstateSize SerializeFMUstate
DeSerializeFMUstate GetDirectionalDerivative EnterEventMode NewDiscreteStates EnterContinuousTimeMode
CompletedIntegratorStep SetTime SetContinuousStates GetDerivatives GetEventIndicators GetContinuousStates
GetNominalsOfContinuousStates SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep GetStatus
GetRealStatus GetIntegerStatus GetBooleanStatus GetStringStatus""".split()

#: columns that differ between two runs of one configuration (timing, where, when)
VOLATILE = ("wall_s", "worker", "finished_utc", "recording")


def write_spec(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def read_table(out: Path):
    import pandas as pd
    return pd.read_parquet(out / "results.parquet").sort_values("point").reset_index(drop=True)


def comparable(df):
    """The table without the columns that differ from run to run of the same configurations."""
    return df.drop(columns=[c for c in VOLATILE if c in df.columns])


def aborting_fmu(dest: Path) -> Path:
    """The project's plant FMU with its binary replaced by one whose every FMI function calls abort(): a
    third-party FMU that kills the process it runs in (SIGABRT), as a crashing native FMU does."""
    from cosim.plant.build import build_plant_fmu
    src = dest.with_suffix(".c")
    src.write_text("#include <stdlib.h>\n" + "".join(f"void fmi2{n}(void) {{ abort(); }}\n" for n in FMI2_FUNCTIONS))
    lib = dest.with_suffix(".so")
    subprocess.run([os.environ.get("CC", "gcc"), "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    with zipfile.ZipFile(build_plant_fmu()) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info, lib.read_bytes() if info.filename.endswith(".so") else zin.read(info))
    return dest


def not_an_fmu(dest: Path) -> Path:
    dest.write_text("this file is not a zip archive\n")
    return dest


# -- functions the engines run in their workers --------------------------------------------------------
def square(x: int) -> int:
    return x * x


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is not allowed")
    return x


def abort_on_three(x: int) -> int:
    """Kills its worker process on item 3 (as a segfaulting FMU would); the others take a moment, so
    several are in flight when it dies."""
    if x == 3:
        os.abort()
    time.sleep(0.05)
    return x


def worker_state(_: object) -> dict:
    """What a pool worker found at start: numpy imported before the initializer? the BLAS threads."""
    from cosim.sweep import worker
    return {"numpy_before": worker.state.get("numpy_before"), "blas_threads": worker.blas_threads(),
            "env": os.environ.get("OPENBLAS_NUM_THREADS"), "pid": os.getpid()}


def extract_then_abort(_: object) -> str:
    """An FMU extraction's temporary directory made, then the process killed before it could remove it (as a
    native crash inside the FMU does); returns nothing: the worker dies."""
    path = tempfile.mkdtemp(prefix="cosim-fmu-")
    Path(path, "marker").write_text(path)
    os.abort()
