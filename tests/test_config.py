"""Configuration (cosim/config.py): every error names the key, the value and what is allowed;
--set parsing, TOML files, presets and their precedence."""
from __future__ import annotations

import math
import re

import pytest

from cosim.config import SCHEMA, ConfigError, parse_assignment, resolve


def error_of(**overrides) -> str:
    with pytest.raises(ConfigError) as info:
        resolve("paper", overrides=overrides)
    return str(info.value)


def assert_names(msg: str, key: str, value: str, *allowed: str):
    """The message names the key, the offending value and (each fragment of) what is allowed."""
    assert key in msg, msg
    assert value in msg, msg
    for a in allowed:
        assert a in msg, msg


@pytest.mark.parametrize("key", ["control.mu", "control.mu2"])
@pytest.mark.parametrize("value", [0, 0.0, -1e-3])
def test_regularisation_must_be_positive(key, value):
    assert_names(error_of(**{key: value}), key, repr(float(value)), "> 0")


def test_samples_above_n():
    msg = error_of(**{"control.samples": 102})   # N = 2·50 + 1 = 101
    assert_names(msg, "control.samples", "102", "101")
    assert "≤" in msg
    resolve("paper", overrides={"control.samples": 101})      # K = N is fine
    msg = error_of(**{"basis.harmonics": 10, "control.samples": 22})
    assert_names(msg, "control.samples", "22", "21", "basis.harmonics")


@pytest.mark.parametrize("value", [50.5, "50", "fifty", True])
def test_harmonics_must_be_an_integer(value):
    assert_names(error_of(**{"basis.harmonics": value}), "basis.harmonics", repr(value), "integer")


def test_integer_range_and_integral_float():
    assert_names(error_of(**{"basis.harmonics": 0}), "basis.harmonics", "0", "≥ 1")
    assert resolve("paper", overrides={"basis.harmonics": 40.0})["basis.harmonics"] == 40
    assert isinstance(resolve("paper", overrides={"basis.harmonics": 40.0})["basis.harmonics"], int)


@pytest.mark.parametrize("key,suggestion", [("control.mu3", "control.mu2"), ("contrl.mu", "control.mu"),
                                            ("sim.step_per_period", "sim.steps_per_period")])
def test_unknown_key_with_suggestion(key, suggestion):
    msg = error_of(**{key: 1})
    assert repr(key) in msg and "unknown" in msg
    assert re.search(r"did you mean .*" + re.escape(suggestion), msg), msg


def test_unknown_key_without_close_match():
    msg = error_of(**{"zzz": 1})
    assert "'zzz'" in msg and "cosim keys" in msg


@pytest.mark.parametrize("key,value,options", [
    ("basis.kind", "polar", ["'complex'", "'real'"]),
    ("basis.grid", "half", ["'closed'", "'open'"]),
    ("control.method", "l0", ["'l1'", "'l2'", "'l2-truncated'"]),
    ("dac.kind", "soh", ["'ideal'", "'zoh'", "'foh'"]),
    ("plant.fmi_version", "1.0", ["'2.0'", "'3.0'"]),
])
def test_bad_choice(key, value, options):
    assert_names(error_of(**{key: value}), key, repr(value), *options)


def test_missing_fmu_file(tmp_path):
    missing = str(tmp_path / "nope.fmu")
    assert_names(error_of(**{"plant.model": "fmu", "plant.fmu": missing}), "plant.fmu", missing, ".fmu", "empty")
    # the exact path does not load the FMU, so the file is not required there
    resolve("paper", overrides={"plant.model": "exact", "plant.fmu": missing})


@pytest.mark.parametrize("key", ["plant.b", "plant.c", "plant.x0"])
def test_dimension_mismatch(key):
    msg = error_of(**{key: [0.0, 1.0, 2.0]})
    assert_names(msg, key, "[0.0, 1.0, 2.0]", "2 entries", "plant.A")
    resolve("paper", overrides={"plant.A": [[0, 1, 0], [0, 0, 1], [-6, -11, -6]], "plant.b": [0, 0, 1],
                                "plant.c": [1, 0, 0], "plant.x0": [0, 0, 0]})


def test_non_square_matrix():
    assert_names(error_of(**{"plant.A": [[0, 1], [2]]}), "plant.A", "[[0, 1], [2]]", "square")


def test_reference_above_band_limit():
    # ω_M = 2πM/T = M for T = 2π: with M = 50, 60 rad/s is outside V_M and 50 rad/s inside
    msg = error_of(**{"reference.sin": [[1.0, 60.0]]})
    assert_names(msg, "reference.sin[0]", "60", "band limit", "50", "basis.harmonics")
    msg = error_of(**{"reference.cos": [[1.0, 5.0], [0.5, -51.0]]})
    assert_names(msg, "reference.cos[1]", "-51", "50")
    resolve("paper", overrides={"reference.sin": [[1.0, 50.0]]})
    # band limit follows the period: T = π doubles ω_M
    resolve("paper", overrides={"sim.period": "pi", "reference.sin": [[1.0, 99.0]]})


@pytest.mark.parametrize("value", [801, 3])
def test_odd_steps_per_period(value):
    assert_names(error_of(**{"sim.steps_per_period": value}), "sim.steps_per_period", str(value), "even")


def test_ideal_dac_with_cs_fmu():
    msg = error_of(**{"dac.kind": "ideal", "plant.model": "fmu", "plant.interface": "cs"})
    assert_names(msg, "dac.kind", "'ideal'", "'foh'", "'zoh'", "'me'", "'exact'")
    resolve("paper", overrides={"dac.kind": "ideal", "plant.interface": "me"})
    resolve("paper", overrides={"dac.kind": "ideal", "plant.model": "exact"})


def test_foh_with_fmi3_cs():
    msg = error_of(**{"plant.fmi_version": "3.0", "dac.kind": "foh"})
    assert "dac.kind" in msg and "'foh'" in msg and "'zoh'" in msg


@pytest.mark.parametrize("value", ["2*pj", "inf", "import os", [1]])
def test_bad_number(value):
    msg = error_of(**{"sim.period": value})
    assert "sim.period" in msg and repr(value) in msg and "number" in msg


# -- --set ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("text,key,value", [
    ("control.mu=0.01", "control.mu", 0.01),
    ("sim.periods=5", "sim.periods", 5),
    ("control.mu = 1e-3", "control.mu", 1e-3),
    ("plant.b=[0, 1]", "plant.b", [0, 1]),
    ("reference.sin=[[1.0, 10.0], [0.5, 3]]", "reference.sin", [[1.0, 10.0], [0.5, 3]]),
    ("basis.kind=real", "basis.kind", "real"),
    ("dac.kind='zoh'", "dac.kind", "zoh"),
    ('plant.fmu="my plant.fmu"', "plant.fmu", "my plant.fmu"),
    ("plant.fmu=/tmp/a=b.fmu", "plant.fmu", "/tmp/a=b.fmu"),   # split at the first '=' only
    ("sim.period=2*pi", "sim.period", "2*pi"),
    ("reference.sin=[]", "reference.sin", []),
])
def test_parse_assignment(text, key, value):
    k, v = parse_assignment(text)
    assert k == key
    assert v == value and type(v) is type(value)


def test_parse_assignment_needs_equals():
    with pytest.raises(ConfigError, match=r"key=value"):
        parse_assignment("control.mu")


@pytest.mark.parametrize("expr,expected", [("2*pi", 2 * math.pi), ("pi/2", math.pi / 2), ("-(1+2)*pi", None),
                                           ("2**3", 8.0), ("6.5", 6.5)])
def test_set_expressions_resolve(expr, expected):
    key, value = parse_assignment(f"sim.period={expr}")
    if expected is None:   # negative: an expression that parses but is not allowed as a period
        assert_names(error_of(**{key: value}), "sim.period", "> 0")
        return
    cfg = resolve("paper", overrides={key: value})
    assert cfg["sim.period"] == pytest.approx(expected, rel=1e-15)


def test_set_values_reach_the_config():
    overrides = dict(parse_assignment(s) for s in ["control.mu=0.01", "basis.kind=real", "plant.b=[0, 2]",
                                                   "sim.period=pi", "control.samples=20"])
    cfg = resolve("paper", overrides=overrides)
    assert cfg["control.mu"] == 0.01 and cfg["basis.kind"] == "real" and cfg["plant.b"] == [0.0, 2.0]
    assert cfg["sim.period"] == pytest.approx(math.pi) and cfg["control.samples"] == 20


# -- files and presets -------------------------------------------------------------------------------
def test_toml_file_loading_and_precedence(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('[control]\nmu = 0.01\nmethod = "l2"\n\n[sim]\nperiod = "2*pi"\nperiods = 7\n\n'
                 '[reference]\nsin = [[2.0, "pi"]]\n')
    cfg = resolve("paper", file=f)
    assert cfg["control.mu"] == 0.01 and cfg["control.method"] == "l2" and cfg["sim.periods"] == 7
    assert cfg["sim.period"] == pytest.approx(2 * math.pi, rel=1e-15)
    assert cfg["reference.sin"] == [[2.0, pytest.approx(math.pi)]]
    assert cfg["control.mu2"] == SCHEMA["control.mu2"].default       # untouched keys keep defaults
    assert cfg.source == str(f)
    # overrides beat the file, the file beats the preset
    cfg = resolve("paper-step", file=f, overrides={"control.mu": 0.5})
    assert cfg["control.mu"] == 0.5 and cfg["sim.periods"] == 7
    assert cfg["reference.offset"] == 1.0 and cfg["reference.sin"] == [[2.0, pytest.approx(math.pi)]]
    # dotted keys inside a file work too
    g = tmp_path / "dotted.toml"
    g.write_text('control.mu = 0.02\nplant.model = "exact"\n')
    assert resolve(None, file=g)["control.mu"] == 0.02


def test_toml_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[control\nmu = 1\n")
    with pytest.raises(ConfigError, match=re.escape(str(bad)) + ".*not valid TOML"):
        resolve("paper", file=bad)
    with pytest.raises(ConfigError, match=r"does not exist"):
        resolve("paper", file=tmp_path / "missing.toml")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[control]\nmuu = 1\n")
    with pytest.raises(ConfigError, match=r"'control.muu'.*did you mean control.mu"):
        resolve("paper", file=unknown)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[basis]\nharmonics = \"50\"\n")
    with pytest.raises(ConfigError, match=r"basis.harmonics = '50': expected an integer"):
        resolve("paper", file=wrong)


def test_unknown_preset():
    with pytest.raises(ConfigError) as info:
        resolve("papr")
    msg = str(info.value)
    assert "'papr'" in msg and "paper" in msg and "paper-step" in msg


def test_presets_and_defaults():
    cfg = resolve("paper")
    for key, spec in SCHEMA.items():   # the paper preset is the validated defaults
        assert cfg[key] == spec.check(key, spec.default), key
    assert cfg["sim.period"] == pytest.approx(2 * math.pi)
    assert cfg["basis.harmonics"] == 50 and cfg["control.samples"] == 33 and cfg["control.mu"] == 0.002
    step = resolve("paper-step")
    assert step["reference.offset"] == 1.0 and step["reference.sin"] == [] and step["reference.cos"] == []
    assert cfg.n_coeffs == 101


def test_replace_is_validated():
    cfg = resolve("paper")
    assert cfg.replace(**{"control.method": "l2"})["control.method"] == "l2"
    with pytest.raises(ConfigError, match="control.mu2"):
        cfg.replace(**{"control.mu2": -1})


def test_a_budget_below_an_empty_packet_is_a_configuration_error():
    with pytest.raises(ConfigError, match=r"channel.budget_bits = 24: even an empty packet needs 51 bits .*'bitmap'"):
        resolve(overrides={"channel.budget_bits": 24, "channel.index_coding": "bitmap"})
    resolve(overrides={"channel.budget_bits": 24, "channel.index_coding": "auto"})          # auto sends nothing
    resolve(overrides={"channel.budget_bits": 24, "channel.index_coding": "bitmap", "channel.enabled": False})


def test_replace_is_resolve_of_every_value():
    """``Config.replace`` checks only the changed keys: the same values, in the same order, as resolving all."""
    from cosim.config import SCHEMA, resolve
    base = resolve("paper", overrides={"plant.parameters.k": 3.0, "sim.period": "pi"})
    changes = {"control.method": "l2", "sim.steps_per_period": 400, "plant.parameters.d": 1.5, "sim.period": "2*pi"}
    fast = base.replace(**changes)
    slow = resolve(overrides={**base.values, **changes}, source=base.source)
    assert fast.values == slow.values and list(fast.values) == list(slow.values) and fast.source == slow.source
    for key, spec in SCHEMA.items():            # every key's check is idempotent: what the fast path relies on
        assert spec.check(key, base.values[key]) == base.values[key], key
