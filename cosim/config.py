"""Run configuration: dotted keys, presets, TOML files and ``--set key=value`` overrides.

Every key has a type, a default and a check; an unknown key or a bad value raises ``ConfigError``
naming the key, the value and what is allowed.  ``resolve`` applies preset → file → overrides and
validates the whole configuration (including cross-key rules such as K ≤ N) before anything runs,
so a bad configuration never leaves a half-written run directory behind.

Every choice the paper leaves open is a key (see DESIGN.md): ``basis.grid`` (with or without t = T),
``control.start`` (cold/warm FISTA), ``control.iterations``, ``control.step`` (the 1/L step),
``basis.kind`` (complex or real basis), ``metrics.nonzero_count`` (complex entries or real and
imaginary parts), ``control.cost_scale`` (sum, integral or nyquist), ``control.sampler`` (how the K
samples are drawn) and ``dac.kind`` (ideal, ZOH, FOH).
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .config_values import (ConfigError, DYNAMIC_PREFIXES, _compute_time, _names, _number, boolean, choice,
                            harmonic_terms, integer, matrix, nonnegative, positive, probability, text, vector)
from .network.keys import CHANNEL_HELP, CHANNEL_KEYS


@dataclass(frozen=True)
class Key:
    default: Any
    check: Callable[[str, Any], Any]
    help: str


SCHEMA: dict[str, Key] = {
    "sim.periods": Key(101, integer(1), "number of control periods k = 0..periods−1"),
    "sim.period": Key("2*pi", positive, "control period T in seconds (expressions in pi allowed)"),
    "sim.steps_per_period": Key(800, integer(2), "communication steps L per period (DAC rate L/T); even"),
    "sim.seed": Key(0, integer(0), "seed of the random sampling (and of the link)"),
    "sim.open_loop": Key(True, boolean, "compare with the open loop (u = 0 on the same plant path): verdict "
                                        "'poor' when the loop is not better, or when its error grows"),
    "sim.divergence_bound": Key(1e6, positive, "‖x[k]‖ above this ends the run as unstable"),
    "basis.harmonics": Key(50, integer(1), "M: highest harmonic; N = 2M+1 coefficients"),
    "basis.kind": Key("complex", choice("complex", "real"), "complex exponentials (paper) or real cos/sin"),
    "basis.grid": Key("open", choice("closed", "open"), "sample grid with t = T (closed, as written) or [0, T)"),
    "control.method": Key("l1", choice("l1", "l2", "l2-truncated"), "controller: ℓ1 FISTA, L2-optimal, truncated L2"),
    "control.samples": Key(33, integer(1), "K: random samples per period (K ≤ N)"),
    "control.sampler": Key("permutation", choice("permutation", "choice"),
                           "how the K sample indices are drawn from the seeded generator: rng.permutation(N)[:K] "
                           "or rng.choice(N, K, replace=False) (other draws for the same seed)"),
    "control.mu": Key(0.002, positive, "μ: ℓ1 regularisation"),
    "control.mu2": Key(0.0005, positive, "μ₂: L2 regularisation"),
    "control.iterations": Key(10, integer(1), "FISTA iterations per period"),
    "control.start": Key("warm", choice("cold", "warm"), "FISTA start: zero (cold) or θ[k−1] (warm)"),
    "control.step": Key("bound", choice("bound", "sampled"),
                        "FISTA step 1/L: L = 2‖G‖² (bound, valid for every U) or 2‖UG‖² per period (sampled)"),
    "control.cost_scale": Key("nyquist", choice("sum", "integral", "nyquist"),
                              "data terms: sums as written; ≈ the integral (ℓ1 T/K, L2 T/N per sample); or nyquist, "
                              "a mixed reading (ℓ1 samples weighted by h = T/N, i.e. J1 with μ/h; L2 as written)"),
    "control.truncation": Key("shadow", choice("shadow", "history"),
                              "l2-truncated: s_k from ℓ1 at the same state (shadow) or an ℓ1 run's history"),
    "control.compute_s": Key(0.0, _compute_time,
                             "controller compute time c_k in simulated seconds: θ[k] leaves at kT + σ_k + c_k "
                             "(σ_k: when x[k] arrived); a number (deterministic) or \"measured\" (the wall time of "
                             "the controller step)"),
    "control.delay_compensation": Key("none", choice("none", "fixed", "measured"),
                                      "model the actuation delay d_k in the controller (the pre-arrival command "
                                      "as a known term): none (the paper), fixed (control.delay_s) or measured "
                                      "(control.delay_quantile of the delays applied so far)"),
    "control.delay_s": Key(0.0, nonnegative, "fixed delay estimate d in seconds (0..T); also the measured mode's "
                                             "estimate before the first delay is known"),
    "control.delay_window": Key("action", choice("action", "period"),
                                "compensation: fit θ[k] on the interval it acts on, (kT + d, (k+1)T + d] (action), "
                                "or on period k only (period)"),
    "control.delay_quantile": Key(0.9, probability, "measured mode: the quantile of the past actuation delays "
                                                    "the controller assumes"),
    "control.horizon": Key(1, integer(1), "H: periods each packet's plan covers (sparse packetized predictive "
                                          "control); the plant plays the plan on when packets are lost; 1 = the "
                                          "paper's loop"),
    "control.terminal_weight": Key(1.0, positive, "ρ: weight of the plan's last period's error (control.horizon > 1)"),
    "reference.offset": Key(0.0, _number, "constant part of r(t)"),
    "reference.sin": Key([[1.0, 10.0]], harmonic_terms, "[[amplitude, omega], ...] sine terms of r(t)"),
    "reference.cos": Key([[1.0, 5.0]], harmonic_terms, "[[amplitude, omega], ...] cosine terms of r(t)"),
    "plant.model": Key("fmu", choice("fmu", "exact"), "FMU stepped by fmpy, or the exact LTI period map"),
    "plant.fmu": Key("", text, "FMU file; empty = the project's own plant, built from fmus/"),
    "plant.fmi_version": Key("2.0", choice("2.0", "3.0"), "FMI version of the built-in plant FMU"),
    "plant.interface": Key("cs", choice("cs", "me"), "Co-Simulation or Model Exchange"),
    "plant.input": Key("u", text, "name of the FMU's input variable"),
    "plant.output": Key("y", text, "name of the FMU's output variable"),
    "plant.A": Key([[0.0, 1.0], [-50.0, -15.0]], matrix, "A (paper: α = 5, β = 10)"),
    "plant.b": Key([0.0, 1.0], vector, "b"),
    "plant.c": Key([-5.0, 1.0], vector, "c"),
    "plant.d": Key(0.0, _number, "feedthrough d"),
    "plant.x0": Key([0.0, 0.0], vector, "initial state x(0)"),
    "plant.states": Key([], lambda k, v: _names(k, v),
                        "state variables the sensor reads (default: the FMU's derivative-linked states)"),
    "plant.model_source": Key("auto", choice("auto", "config", "identify"),
                              "controller model: (A, b, c, d) from config, identified from the FMU, or auto "
                              "(config for the built-in plant, identify for plant.fmu)"),
    "plant.rtol": Key(1e-10, positive, "Model Exchange: relative tolerance of the integrator (CVODE)"),
    "plant.atol": Key(1e-12, positive, "Model Exchange: absolute tolerance of the integrator"),
    "plant.solver": Key("auto", choice("auto", "bdf", "adams"),
                        "Model Exchange: auto = a hold DAC's knot intervals by checked exponential steps (one per "
                        "knot, exact for a linear model) where the FMU has no event indicators, else and on a failed "
                        "check CVODE's BDF; bdf / adams = CVODE only (BDF for stiff models, Adams for non-stiff)"),
    "plant.stepping": Key("auto", choice("auto", "python"), "FMU calls from C when possible (auto: a Co-Simulation "
                                                            "period in one call, Model Exchange's right-hand side "
                                                            "and event indicators), or each FMI call from Python"),
    "plant.max_steps": Key(100_000, integer(1), "Model Exchange: most integrator steps between two stops "
                                                "(knots, events) before the model counts as stuck"),
    "dac.kind": Key("foh", choice("ideal", "zoh", "foh"), "DAC between knots: ideal band-limited u, ZOH or FOH"),
    "record.points_per_period": Key(400, integer(0), "y, r, u, e points per period in run.rrd: every ⌊L/n⌋-th "
                                                     "communication point and the period's end (0 = all L+1)"),
    "metrics.nonzero_count": Key("parts", choice("complex", "parts"),
                                 "‖θ‖₀: nonzero complex entries, or nonzero real and imaginary parts"),
    # hardware-in-the-loop runs (cosim hil / cosim node)
    "hil.time_scale": Key(1.0, positive, "HIL pacing: simulated seconds per wall-clock second (1 = real time, "
                                         "100 = a hundred times faster)"),
    "hil.deadline_s": Key(0.01, nonnegative, "HIL wall-clock allowance added to channel.deadline_s/time_scale "
                                             "for compute, OS and forwarder (the total is capped at T/time_scale)"),
    "hil.plant_port": Key(0, integer(0, 65535), "UDP port on 127.0.0.1 where the plant receives SPARSE_CONTROL "
                                                "(0 = ephemeral)"),
    "hil.controller_port": Key(0, integer(0, 65535), "UDP port on 127.0.0.1 where the controller receives "
                                                     "PLANT_STATE (0 = ephemeral)"),
    "hil.link_port": Key(0, integer(0, 65535), "UDP port on 127.0.0.1 of the link forwarder (controller → plant; "
                                               "0 = ephemeral)"),
    "hil.state_link": Key("direct", choice("direct", "forwarder"), "PLANT_STATE path: direct, or through a second "
                                                                   "(ideal) forwarder"),
    "hil.peer_lost_periods": Key(3, integer(1), "periods without frames after which a node reports its peer lost"),
    "hil.startup_timeout_s": Key(30.0, positive, "wall seconds allowed for a node to start (build the FMU, "
                                                 "import) before cosim hil gives up"),
}


def _channel_check(name: str):
    def check(key, v):
        from .network.settings import check_channel_key
        try:
            return check_channel_key(name, v)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    return check


def _channel_keys() -> dict[str, Key]:
    defaults = {**CHANNEL_KEYS, "enabled": True}  # the paper default sends real frames over an ideal link
    return {f"channel.{k}": Key(v, _channel_check(k), CHANNEL_HELP[k]) for k, v in defaults.items()}


SCHEMA.update(_channel_keys())

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "paper-step": {"reference.offset": 1.0, "reference.sin": [], "reference.cos": []},
    # plants where stability is at stake (issue 16): the paper's loop and output c = [−5, 1] (its zero at +5),
    # with poles +0.1 and −5 (open-loop unstable: ρ(A_T) = e^{0.1·2π} ≈ 1.87 per period) …
    "unstable": {"plant.A": [[0.0, 1.0], [0.5, -4.9]]},
    # … and a lightly damped resonance between the reference's 5 and 10 rad/s (ω = 7 rad/s, ζ = 0.005)
    "resonant": {"plant.A": [[0.0, 1.0], [-49.0, -0.07]]},
    # … and a slow, well-damped plant (poles −1, −2, y = x₁), where the small-gain certificate holds for
    # few iterations (docs/stability.md)
    "slow": {"plant.A": [[0.0, 1.0], [-2.0, -3.0]], "plant.c": [1.0, 0.0]},
}


class Config:
    """A validated, flat mapping of dotted keys to values."""

    def __init__(self, values: dict[str, Any], source: str = ""):
        self.values = dict(values)
        self.source = source

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def section(self, name: str) -> dict[str, Any]:
        p = name + "."
        return {k[len(p):]: v for k, v in self.values.items() if k.startswith(p)}

    def nested(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in self.values.items():
            head, tail = k.split(".", 1)
            out.setdefault(head, {})[tail] = v
        return out

    def replace(self, **changes) -> "Config":
        """A copy with keys changed (``replace(**{"control.method": "l2"})``), validated: the changed keys
        checked, then the cross-key rules (the others were checked when this configuration was made, and a
        key's check gives a checked value back unchanged) — what ``resolve`` of every value would give, at a
        fraction of its cost (a study derives thousands of configurations)."""
        values = dict(self.values)
        for key, value in changes.items():
            check_known(key)
            values[key] = (SCHEMA.get(key) or _dynamic_key(key)).check(key, value)
        _cross_checks(values)
        return Config(values, source=self.source)

    @property
    def n_coeffs(self) -> int:
        return 2 * self["basis.harmonics"] + 1


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def parse_assignment(text_: str) -> tuple[str, Any]:
    """``key=value`` with a TOML value (numbers, strings, lists, booleans); bare words are strings."""
    if "=" not in text_:
        raise ConfigError(f"--set {text_!r}: expected key=value, e.g. control.mu=0.01")
    key, raw = (s.strip() for s in text_.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _dynamic_key(key: str) -> Key | None:
    for prefix, check in DYNAMIC_PREFIXES.items():
        if key.startswith(prefix) and len(key) > len(prefix):
            return Key(None, check, f"FMU variable {key[len(prefix):]!r}")
    return None


def check_known(key: str):
    if key not in SCHEMA and _dynamic_key(key) is None:
        close = difflib.get_close_matches(key, list(SCHEMA), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else "; `cosim keys` lists them all"
        raise ConfigError(f"unknown configuration key {key!r}{hint}")


def load_file(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        return flatten(tomllib.loads(p.read_text()))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {e}") from None


def resolve(preset: str | None = "paper", file: str | Path | None = None,
            overrides: dict[str, Any] | None = None, source: str = "") -> Config:
    """preset → TOML file → overrides, each key checked, then the cross-key rules."""
    if preset is not None and preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)} (or give a .toml file)")
    raw: dict[str, Any] = {k: s.default for k, s in SCHEMA.items()}
    layers = [PRESETS.get(preset or "paper", {})]
    if file is not None:
        layers.append(load_file(file))
    layers.append(overrides or {})
    for layer in layers:
        for key, value in layer.items():
            check_known(key)
            raw[key] = value
    values = {key: (SCHEMA.get(key) or _dynamic_key(key)).check(key, v) for key, v in raw.items()}
    _cross_checks(values)
    return Config(values, source=source or (str(file) if file else (preset or "paper")))


def _cross_checks(v: dict[str, Any]):
    n = 2 * v["basis.harmonics"] + 1
    if v["control.samples"] > n:
        raise ConfigError(f"control.samples = {v['control.samples']}: K must be ≤ N = 2M+1 = {n} "
                          f"(basis.harmonics = {v['basis.harmonics']})")
    if v["sim.steps_per_period"] % 2:
        raise ConfigError(f"sim.steps_per_period = {v['sim.steps_per_period']}: must be even "
                          "(the period error integral is Simpson's rule on pairs of steps where u does not jump; "
                          "cosim.model.metrics)")
    nx = len(v["plant.A"])
    for key in ("plant.b", "plant.c", "plant.x0"):
        if len(v[key]) != nx:
            raise ConfigError(f"{key} = {v[key]!r}: must have {nx} entries, the size of plant.A")
    omega_max = 2 * math.pi * v["basis.harmonics"] / v["sim.period"]
    for key in ("reference.sin", "reference.cos"):
        for i, (_, w) in enumerate(v[key]):
            if abs(w) > omega_max * (1 + 1e-12):
                raise ConfigError(f"{key}[{i}] omega = {w}: above the band limit ω_M = 2πM/T = {omega_max:g} "
                                  "rad/s; the paper assumes r_k ∈ V_M (raise basis.harmonics)")
    for key in ("channel.deadline_s", "channel.state_deadline_s", "control.delay_s"):
        if v[key] is not None and v[key] > v["sim.period"]:
            raise ConfigError(f"{key} = {v[key]}: must be in [0, T = {v['sim.period']:g}] s")
    if isinstance(v["control.compute_s"], float) and v["control.compute_s"] >= v["sim.period"]:
        raise ConfigError(f"control.compute_s = {v['control.compute_s']}: must be in [0, T = {v['sim.period']:g}) s "
                          "(θ[k] has to leave within its period)")
    h = v["control.horizon"]
    if h > 1:
        if v["control.method"] == "l2-truncated":
            raise ConfigError(f"control.horizon = {h} with control.method = 'l2-truncated': a plan is computed by "
                              "l1 (sparse) or l2 (dense); set control.method to one of them or control.horizon = 1")
        if h > 32 or h * n > 4096:
            raise ConfigError(f"control.horizon = {h}: a plan of H·N = {h * n} coefficients is more than this "
                              "controller solves per period (H ≤ 32 and H·N ≤ 4096)")
    if v["control.delay_compensation"] != "none":
        source = v["plant.model_source"]
        if source == "identify" or (source == "auto" and v["plant.model"] == "fmu" and v["plant.fmu"]):
            raise ConfigError(f"control.delay_compensation = {v['control.delay_compensation']!r} needs the plant "
                              "model (A, b, c, d) for the delayed maps G_d: set plant.model_source = 'config' with "
                              "plant.A, plant.b, plant.c, plant.d, or control.delay_compensation = 'none'")
    if v["channel.enabled"] and v["channel.budget_bits"] is not None:
        from channel.codec import empty_packet_bits, index_space
        m = index_space(n, v["basis.kind"])
        if v["channel.budget_bits"] < (empty := empty_packet_bits(v["channel.index_coding"], m)):
            raise ConfigError(f"channel.budget_bits = {v['channel.budget_bits']}: even an empty packet needs {empty} "
                              f"bits with channel.index_coding = {v['channel.index_coding']!r} (n = {m}): raise the "
                              "budget, or use index_coding = 'auto'")
    if v["channel.signing_key_file"] and v["channel.signing_passphrase_file"]:
        raise ConfigError("channel.signing_key_file and channel.signing_passphrase_file are both set: give one")
    for key, what in (("channel.signing_key_file", "32 raw bytes or 64 hex characters"),
                      ("channel.signing_passphrase_file", "a passphrase")):
        if v[key] and not Path(v[key]).exists():
            raise ConfigError(f"{key} = {v[key]!r}: no such file (expected {what}, mode 600)")
    if v["plant.model"] == "fmu":
        if v["plant.fmu"] and not Path(v["plant.fmu"]).is_file():
            raise ConfigError(f"plant.fmu = {v['plant.fmu']!r}: no such file (give the path of an .fmu, or "
                              "leave it empty for the built-in plant)")
        if v["plant.interface"] == "cs" and v["dac.kind"] == "ideal":
            raise ConfigError("dac.kind = 'ideal' cannot drive a Co-Simulation FMU (one input value per step): "
                              "use dac.kind = 'foh' or 'zoh', plant.interface = 'me', or plant.model = 'exact'")
        if (v["plant.interface"] == "cs" and v["dac.kind"] == "foh" and v["plant.fmi_version"] == "3.0"
                and not v["plant.fmu"]):
            raise ConfigError("dac.kind = 'foh' needs input derivatives, which FMI 3.0 Co-Simulation lacks: "
                              "use dac.kind = 'zoh' with plant.fmi_version = '3.0'")
