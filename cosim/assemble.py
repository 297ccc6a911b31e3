"""From a configuration to the nodes of Fig. 1: the plant model, the plant node, the controller's settings,
the reference and the channel.  The single-process loop and the HIL nodes build their pieces here, so
both run the same plant, DAC, controller and reference for the same configuration.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .config import Config
from .control.controller import ControlSettings
from .model.basis import Basis
from .model.dac import Dac
from .model.lti import PeriodModel, StateSpace
from .model.reference import reference
from .network.ideal import Channel, IdealChannel
from .plant.errors import FmuSetupError, UnfitModelError
from .plant.exact import ExactPlant


def make_channel(cfg: Config) -> Channel:
    """``channel.enabled``: real frames over the emulated link (``cosim.network.channel``), else ideal."""
    if not cfg["channel.enabled"]:
        return IdealChannel(cfg["sim.period"])
    from .network.channel import NetworkChannel
    section = {k: v for k, v in cfg.section("channel").items() if k != "enabled"}
    return NetworkChannel.from_config(section, cfg.n_coeffs, cfg["basis.kind"], cfg["sim.period"], cfg["sim.seed"],
                                      horizon=cfg["control.horizon"])


def reference_function(cfg: Config) -> Callable[[np.ndarray], np.ndarray]:
    """r(t) = offset + Σ a sin(ωt) + Σ a cos(ωt) (paper: sin 10t + cos 5t)."""
    offset, sins, coss = cfg["reference.offset"], cfg["reference.sin"], cfg["reference.cos"]

    def r(t: np.ndarray) -> np.ndarray:
        return reference(t, offset, sins, coss)
    return r


def build_plant_model(cfg: Config) -> tuple[StateSpace, Basis, Dac]:
    plant = StateSpace(cfg["plant.A"], cfg["plant.b"], cfg["plant.c"], cfg["plant.d"])
    basis = Basis(cfg["sim.period"], cfg["basis.harmonics"], cfg["basis.kind"])
    dac = Dac(basis, cfg["dac.kind"], cfg["sim.steps_per_period"])
    return plant, basis, dac


def control_settings(cfg: Config) -> ControlSettings:
    c = cfg.section("control")
    return ControlSettings(method=c["method"], samples=c["samples"], sampler=c["sampler"], mu=c["mu"], mu2=c["mu2"],
                           iterations=c["iterations"], start=c["start"], step=c["step"],
                           cost_scale=c["cost_scale"], grid=cfg["basis.grid"], truncation=c["truncation"],
                           delay_compensation=c["delay_compensation"], delay_s=c["delay_s"],
                           delay_quantile=c["delay_quantile"], delay_window=c["delay_window"],
                           pre_arrival=cfg["channel.dropout"], horizon=c["horizon"],
                           terminal_weight=c["terminal_weight"])


def builtin_plant_parameters(cfg: Config) -> dict[str, float]:
    """Parameter values for the project's own plant FMU (A, b, c, d, x0 by element name)."""
    A = cfg["plant.A"]
    params = {f"A[{i + 1},{j + 1}]": A[i][j] for i in range(len(A)) for j in range(len(A))}
    for name in ("b", "c", "x0"):
        params.update({f"{name}[{i + 1}]": v for i, v in enumerate(cfg[f"plant.{name}"])})
    params["d"] = cfg["plant.d"]
    return params


def plant_fmu_path(cfg: Config, plant: StateSpace):
    """The FMU file the plant node runs: ``plant.fmu``, or the built-in plant's (built on demand); None for the
    exact plant."""
    if cfg["plant.model"] == "exact":
        return None
    if cfg["plant.fmu"]:
        return cfg["plant.fmu"]
    from .plant.build import build_plant_fmu
    return build_plant_fmu(fmi_version=cfg["plant.fmi_version"], nx=plant.n_states)


def make_plant(cfg: Config, plant: StateSpace, dac: Dac):
    """The plant node: exact LTI map, or the FMU (built-in plant built on demand).

    ``plant.parameters.NAME`` set the FMU's parameters by name (over the built-in plant's A, b, c, d,
    x0); ``plant.states`` names the variables the sensor reads.
    """
    if cfg["plant.model"] == "exact":
        return ExactPlant(plant, dac, np.array(cfg["plant.x0"]))
    from .plant.fmu import FmuPlant
    path = plant_fmu_path(cfg, plant)
    params: dict[str, Any] = builtin_plant_parameters(cfg) if not cfg["plant.fmu"] else {}
    params.update(cfg.section("plant.parameters"))
    return FmuPlant(path, dac, interface=cfg["plant.interface"], input_name=cfg["plant.input"],
                    output_name=cfg["plant.output"], parameters=params,
                    rtol=cfg["plant.rtol"], atol=cfg["plant.atol"], states=cfg["plant.states"] or None,
                    solver=cfg["plant.solver"], max_steps=cfg["plant.max_steps"], stepping=cfg["plant.stepping"])


def controller_model(cfg: Config, plant_ss: StateSpace, dac: Dac, open_plant: Callable[[], Any],
                     progress: Callable[[int, int], None] | None = None):
    """``plant.model_source``: the controller's model from (A, b, c, d) or identified from the FMU.

    auto: config for the exact plant and the built-in FMU, identify for any ``plant.fmu``.
    """
    source = cfg["plant.model_source"]
    if source == "auto":
        source = "identify" if (cfg["plant.model"] == "fmu" and cfg["plant.fmu"]) else "config"
    if source == "config":
        return PeriodModel.shared(plant_ss, dac)
    if cfg["plant.model"] != "fmu":
        raise FmuSetupError("plant.model_source = 'identify' needs plant.model = 'fmu'")
    from .model.basis import sample_times
    from .plant.identify import identify
    times = sample_times(dac.basis.period, dac.basis.n_coeffs, cfg["basis.grid"])
    plant = open_plant()
    try:
        known = None if cfg["plant.fmu"] else plant_ss
        model = identify(plant, dac, times, known=known, seed=cfg["sim.seed"], progress=progress)
    finally:
        plant.close()
    if model.report["stop"]:
        raise UnfitModelError(" ".join(model.report["stop"]))
    return model

