"""The closed loop of the paper's Fig. 1, one period at a time.

    x[k] = S(plant)                 sensor: sample the state at t = kT
    θ[k] = K(k, x[k])               controller (ℓ1 FISTA, L2 or truncated L2)
    θ̂[k] = channel(k, θ[k])         what the plant side received (ideal: θ̂ = θ)
    u_k  = Ψ(θ̂[k])                 DAC
    y_k  = P(u_k) on [kT, (k+1)T)   plant: FMU or the exact LTI map

The nodes only exchange vectors (θ, θ̂, x) and the DAC's step program, so a network channel slots in
between controller and DAC without changing either.  A run that diverges (‖x[k]‖ over the bound or
not finite) stops with verdict ``unstable``; a run whose plant fails stops with verdict ``failed``
and keeps every period completed before the failure.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from .model.basis import Basis, real_coordinates
from .config import Config
from .control.controller import ControlSettings, Controller, group_sizes
from .model.dac import Dac
from .plant.exact import ExactPlant
from .plant.fmu import DacOutput, FmuError, PeriodTrace
from .model.lti import StateSpace
from .model.metrics import nonzeros, rms, simpson_weights, to_db


class Channel(Protocol):
    def transfer(self, k: int, theta: np.ndarray) -> np.ndarray: ...
    def sense(self, k: int, x: np.ndarray) -> np.ndarray: ...


class IdealChannel:
    """The paper's assumption: θ[k] and x[k] arrive unchanged, without delay or loss."""

    def transfer(self, k: int, theta: np.ndarray) -> np.ndarray:
        return theta

    def sense(self, k: int, x: np.ndarray) -> np.ndarray:
        return x


def make_channel(cfg: Config) -> Channel:
    """``channel.enabled``: real frames over the emulated link (``cosim.network.channel``), else ideal."""
    if not cfg["channel.enabled"]:
        return IdealChannel()
    from .network.channel import NetworkChannel
    section = {k: v for k, v in cfg.section("channel").items() if k != "enabled"}
    return NetworkChannel.from_config(section, cfg.n_coeffs, cfg["basis.kind"], cfg["sim.period"], cfg["sim.seed"])


def diverged(k: int, x_next: np.ndarray, e: np.ndarray, bound: float) -> str | None:
    """Why period k ended the run as unstable (state or error not finite, ‖x[k+1]‖ over the bound), or None."""
    if not np.all(np.isfinite(x_next)):
        return f"diverged in period k={k}: the state is no longer finite"
    norm = float(np.linalg.norm(x_next))
    if not np.all(np.isfinite(e)) or norm > bound:
        return f"diverged in period k={k}: ‖x[{k + 1}]‖ = {norm:.3g} > sim.divergence_bound = {bound:g}"
    return None


def reference_function(cfg: Config) -> Callable[[np.ndarray], np.ndarray]:
    """r(t) = offset + Σ a sin(ωt) + Σ a cos(ωt) (paper: sin 10t + cos 5t)."""
    offset, sins, coss = cfg["reference.offset"], cfg["reference.sin"], cfg["reference.cos"]

    def r(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, offset)
        for a, w in sins:
            out += a * np.sin(w * t)
        for a, w in coss:
            out += a * np.cos(w * t)
        return out
    return r


def build_plant_model(cfg: Config) -> tuple[StateSpace, Basis, Dac]:
    plant = StateSpace(cfg["plant.A"], cfg["plant.b"], cfg["plant.c"], cfg["plant.d"])
    basis = Basis(cfg["sim.period"], cfg["basis.harmonics"], cfg["basis.kind"])
    dac = Dac(basis, cfg["dac.kind"], cfg["sim.steps_per_period"])
    return plant, basis, dac


def control_settings(cfg: Config) -> ControlSettings:
    c = cfg.section("control")
    return ControlSettings(method=c["method"], samples=c["samples"], mu=c["mu"], mu2=c["mu2"],
                           iterations=c["iterations"], start=c["start"], step=c["step"],
                           cost_scale=c["cost_scale"], grid=cfg["basis.grid"], truncation=c["truncation"])


def builtin_plant_parameters(cfg: Config) -> dict[str, float]:
    """Parameter values for the project's own plant FMU (A, b, c, d, x0 by element name)."""
    A = cfg["plant.A"]
    params = {f"A[{i + 1},{j + 1}]": A[i][j] for i in range(len(A)) for j in range(len(A))}
    for name in ("b", "c", "x0"):
        params.update({f"{name}[{i + 1}]": v for i, v in enumerate(cfg[f"plant.{name}"])})
    params["d"] = cfg["plant.d"]
    return params


def make_plant(cfg: Config, plant: StateSpace, dac: Dac):
    """The plant node: exact LTI map, or the FMU (built-in plant built on demand).

    ``plant.parameters.NAME`` set the FMU's parameters by name (over the built-in plant's A, b, c, d,
    x0); ``plant.states`` names the variables the sensor reads.
    """
    if cfg["plant.model"] == "exact":
        return ExactPlant(plant, dac, np.array(cfg["plant.x0"]))
    from .plant.fmu import FmuPlant
    path = cfg["plant.fmu"]
    params: dict[str, Any] = {}
    if not path:
        from .plant.build import build_plant_fmu
        path = build_plant_fmu(fmi_version=cfg["plant.fmi_version"], nx=plant.n_states)
        params = builtin_plant_parameters(cfg)
    params.update(cfg.section("plant.parameters"))
    return FmuPlant(path, dac, interface=cfg["plant.interface"], input_name=cfg["plant.input"],
                    output_name=cfg["plant.output"], parameters=params,
                    rtol=cfg["plant.rtol"], atol=cfg["plant.atol"], states=cfg["plant.states"] or None)


@dataclass
class Result:
    """Everything one run produced; per-period arrays have one row per completed period."""

    config: Config
    verdict: str = "ok"                    # ok | unstable | failed
    message: str = ""
    theta: list[np.ndarray] = field(default_factory=list)      # θ[k] (basis coordinates)
    theta_hat: list[np.ndarray] = field(default_factory=list)  # θ̂[k] applied by the DAC
    x: list[np.ndarray] = field(default_factory=list)          # x[k] at the start of period k
    x_final: np.ndarray | None = None
    nonzeros: list[int] = field(default_factory=list)
    groups: list[int] = field(default_factory=list)            # nonzero groups (transmitted units)
    error_sq: list[float] = field(default_factory=list)        # ‖e_k‖₂²
    traces: list[PeriodTrace] = field(default_factory=list)
    controller_us: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def periods(self) -> int:
        return len(self.error_sq)

    @property
    def rms(self) -> float:
        return rms(np.array(self.error_sq), self.config["sim.period"])

    @property
    def error_db(self) -> np.ndarray:
        return to_db(np.sqrt(np.array(self.error_sq)))

    @property
    def average_sparsity(self) -> float:
        return float(np.mean(self.nonzeros)) if self.nonzeros else float("nan")

    def time_grid(self) -> np.ndarray:
        """Absolute times of every trace sample (period k: kT + iτ, i = 0..L)."""
        L, T = self.config["sim.steps_per_period"], self.config["sim.period"]
        i = np.arange(L + 1)
        return np.concatenate([(k * L + i) * (T / L) for k in range(self.periods)]) if self.periods else np.empty(0)

    def summary(self) -> dict[str, Any]:
        s = {
            "verdict": self.verdict,
            "message": self.message,
            "periods_completed": self.periods,
            "periods_requested": self.config["sim.periods"],
            "rms_error": self.rms if self.periods else None,
            "average_sparsity": self.average_sparsity if self.periods else None,
            "nonzero_count_convention": self.config["metrics.nonzero_count"],
            "n_coeffs": self.config.n_coeffs,
            "final_state": None if self.x_final is None else [float(v) for v in self.x_final],
            "controller_median_us": float(np.median(self.controller_us)) if self.controller_us else None,
            "wall_time_s": self.wall_s,
            "config": self.config.nested(),
        }
        s.update(self.extra)
        return s


def run(cfg: Config, channel: Channel | None = None, progress: Callable[[int], None] | None = None,
        on_period: Callable[[int, Result], None] | None = None,
        truncation_schedule: list[int] | None = None) -> Result:
    """One closed-loop run of ``cfg``.  ``progress(k)`` is called after each period."""
    t_start = time.perf_counter()
    plant_ss, basis, dac = build_plant_model(cfg)
    settings = control_settings(cfg)
    if settings.method == "l2-truncated" and settings.truncation == "history" and truncation_schedule is None:
        l1 = run(cfg.replace(**{"control.method": "l1"}))
        truncation_schedule = l1.groups
    reference = reference_function(cfg)
    result = Result(config=cfg)
    from .plant.identify import controller_model  # (A, b, c, d) from config, or G, H identified from the FMU
    try:
        model = controller_model(cfg, plant_ss, dac, lambda: make_plant(cfg, plant_ss, dac))
    except FmuError as err:
        result.verdict, result.message = "failed", f"while identifying the plant model: {err}"
        result.wall_s = time.perf_counter() - t_start
        return result
    if getattr(model, "report", None):
        result.extra["identification"] = model.report
    controller = Controller(model, settings, reference, cfg["sim.seed"],
                            truncation_schedule=truncation_schedule)
    channel = channel or make_channel(cfg)
    L, T = dac.steps_per_period, basis.period
    weights = simpson_weights(L, dac.step)
    grid = dac.knot_times
    bound = cfg["sim.divergence_bound"]
    count = cfg["metrics.nonzero_count"]
    plant = make_plant(cfg, plant_ss, dac)
    try:
        x = plant.state()
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(cfg["sim.periods"]):
                x_seen = channel.sense(k, x)
                t0 = time.perf_counter_ns()
                theta = controller.step(k, x_seen)
                controller_us = (time.perf_counter_ns() - t0) / 1e3
                theta_hat = channel.transfer(k, theta)
                trace = plant.advance(k, DacOutput.of(dac, real_coordinates(theta_hat, basis.kind)))
                x_next = plant.state()
                e = trace.y - reference(k * T + grid)
                divergence = diverged(k, x_next, e, bound)
                if divergence:
                    result.verdict, result.message = "unstable", divergence
                    break
                result.theta.append(theta)
                result.theta_hat.append(theta_hat)
                result.x.append(x)
                result.controller_us.append(controller_us)
                result.nonzeros.append(nonzeros(theta, count))
                result.groups.append(int(np.count_nonzero(group_sizes(real_coordinates(theta, basis.kind),
                                                                      basis.kind))))
                result.error_sq.append(float(weights @ (e * e)))
                result.traces.append(trace)
                x = x_next
                if on_period:
                    on_period(k, result)
                if progress:
                    progress(k)
    except FmuError as err:
        result.verdict = "failed"
        result.message = str(err)
    finally:
        plant.close()
    result.x_final = x
    result.wall_s = time.perf_counter() - t_start
    if hasattr(channel, "summary"):
        _attach_channel_report(result, channel, T)
    return result


def _attach_channel_report(result: Result, channel, period: float) -> None:
    """Channel accounting into the summary, the per-period table and the printed report."""
    s = channel.summary(period)
    result.extra["channel"] = s
    recs = channel.periods[:result.periods]
    result.extra["period_columns"] = {
        "payload_bits": [p.payload_bits for p in recs], "frame_bytes": [p.frame_bytes for p in recs],
        "wire_bits": [p.wire_bits for p in recs], "groups_sent": [p.n_sent for p in recs],
        "quant_error": [p.quant_error for p in recs], "status": [p.status for p in recs],
        "dropout": [int(p.dropout) for p in recs]}
    f = s["frames"]
    result.extra["report_lines"] = [
        f"θ payload           {s['mean_payload_bits']:.1f} bits/period mean, {s['mean_frame_bytes']:.1f} "
        f"MAVLink bytes/period, {s['mean_wire_bits']:.0f} bits/period on the wire with IP/UDP headers",
        f"bit rate            {s['bit_rate_bps']:.1f} bit/s  (dense float32: {s['dense_float32_bits']} bits/period; "
        f"7-bit index + float32: {s['index_float32_pairs_bits']:.0f})",
        f"frames              sent {f['sent']} = delivered {f['delivered']} + late {f['late']} + lost {f['lost']}"
        f" + rejected {f['rejected']}; duplicates {f['duplicate']}; dropout periods {s['dropout_periods']}",
    ]
    if f["sent"] and f["late"] >= f["sent"] / 2:
        result.extra["report_lines"].append(
            f"hint                {f['late']} of {f['sent']} frames arrived after channel.deadline_s = "
            f"{s['deadline_s']:g} s: the link's serialisation and delay need more time; raise "
            "channel.deadline_s (up to T) or channel.rate_bps")
