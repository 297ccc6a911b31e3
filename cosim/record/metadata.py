"""Texts a recording carries about its run: the resolved configuration as TOML, package versions, and
JSON-safe copies of the summary."""
from __future__ import annotations

import json
import math
import sys
from typing import Any

import numpy as np

from typing import TYPE_CHECKING

if TYPE_CHECKING:                  # a writer process reads these texts without loading the configuration code
    from ..config import Config


def config_toml(cfg: "Config") -> str:
    """The resolved config as TOML (keys whose value is none are written as comments)."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        return json.dumps(str(v), ensure_ascii=False)

    lines = [f"# cosim-ncs configuration (source: {cfg.source or 'n/a'})"]
    for section, keys in cfg.nested().items():
        lines += ["", f"[{section}]"]
        for k, v in keys.items():
            lines.append(f"# {k} = none" if v is None else f"{k} = {value(v)}")
    return "\n".join(lines) + "\n"


def recording_head(cfg: Any, recording_id: str) -> dict[str, Any]:
    """What the file's static content needs from the run's configuration, as plain values."""
    M, kind = int(cfg["basis.harmonics"]), cfg["basis.kind"]
    T, L = float(cfg["sim.period"]), int(cfg["sim.steps_per_period"])
    meta = {"recording_id": recording_id, "config_source": cfg.source, "seed": cfg["sim.seed"],
            "plant_model": cfg["plant.model"], "control_method": cfg["control.method"],
            "periods_requested": cfg["sim.periods"], "period_s": T, "steps_per_period": L,
            "basis": f"{kind}, M = {M}, N = {cfg.n_coeffs}", "channel_enabled": cfg["channel.enabled"]}
    return {"T": T, "meta": meta, "config_toml": config_toml(cfg),
            # r(t) as plain numbers (``cosim.model.reference``): the sink computes signals/r itself
            "reference": {"offset": cfg["reference.offset"], "sin": cfg["reference.sin"], "cos": cfg["reference.cos"]},
            # bar chart x axis: m = −M..M (complex) or the real-basis position 0..N−1
            "abscissa": (np.arange(-M, M + 1) if kind == "complex" else np.arange(cfg.n_coeffs)).astype(np.float64),
            "nonzeros_label": f"‖θ‖₀ ({cfg['metrics.nonzero_count']})",
            "name": f"{cfg.source or 'run'} · {cfg['plant.model']} · {cfg['control.method']} · seed {cfg['sim.seed']}"}


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version
    out = {"python": sys.version.split()[0]}
    for name in ("cosim-ncs", "fmpy", "numpy", "scipy", "pymavlink", "rerun-sdk"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else str(f)
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    return str(obj)
