"""The sweep spec: axes as written, ranges, product and zip, record, and every error before a run, naming
the file, the axis, the key and the point."""
from __future__ import annotations

import pytest

from cosim.config import resolve
from cosim.sweep.spec import SpecError, expand, read_spec, spec_from_dict
from cosim.sweep.table import config_hash

from .helpers import AXES_12, SPEC_12, write_spec

BASE = {"base": {"set": {"plant.model": "exact", "sim.periods": 20}}}


def points_of(**data):
    return expand(spec_from_dict({**BASE, **data}, origin="s.toml"))


def test_the_twelve_point_spec_expands_in_order(tmp_path):
    points = expand(read_spec(write_spec(tmp_path / "s.toml", SPEC_12)))
    assert len(points) == 12 and [p.index for p in points] == list(range(12))
    assert list(points[0].axes) == AXES_12
    assert [p.axes["control.mu"] for p in points[::4]] == [0.001, 0.00316227766016838, 0.01]   # slowest
    assert [p.axes["sim.seed"] for p in points[:4]] == [1, 1, 2, 2]
    assert [(p.axes["channel.value_coding"], p.axes["channel.value_bits"]) for p in points[:2]] == \
        [("float32", 12), ("uniform", 8)]                                                   # zipped, fastest
    assert all(p.config["plant.model"] == "exact" and p.config["sim.periods"] == 20 for p in points)
    assert points[5].config.source == "twelve#5"
    assert len({p.hash for p in points}) == 12 and not any(p.record for p in points)


@pytest.mark.parametrize("form, values", [
    ({"linspace": [0.1, 1.1, 11]}, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1]),   # rounded to 15 digits
    ({"logspace": [1e-4, 1e-1, 4]}, [1e-4, 1e-3, 1e-2, 1e-1]),
    ({"linspace": [0.5, 0.5, 1]}, [0.5]),
    ({"values": [0.1, 0.2]}, [0.1, 0.2]),
    ([0.1, 0.2], [0.1, 0.2]),
])
def test_ranges_give_their_values(form, values):
    assert [p.axes["control.mu"] for p in points_of(axes={"control.mu": form})] == values


def test_integer_ranges_include_both_ends():
    assert [p.axes["sim.seed"] for p in points_of(axes={"sim.seed": {"range": [1, 5]}})] == [1, 2, 3, 4, 5]
    assert [p.axes["sim.seed"] for p in points_of(axes={"sim.seed": {"range": [10, 0, -5]}})] == [10, 5, 0]


def test_dotted_toml_keys_channel_keys_and_fmu_parameters_are_axes(tmp_path):
    spec = write_spec(tmp_path / "s.toml", """
[base]
set = {"plant.model" = "exact"}
[axes]
control.mu = {linspace = [0.001, 0.002, 2]}
channel.rate_bps = [1000, 2000]
plant.parameters.range = [1.0]
""")
    points = expand(read_spec(spec))
    assert list(points[0].axes) == ["control.mu", "channel.rate_bps", "plant.parameters.range"]
    assert len(points) == 4 and points[3].config["channel.rate_bps"] == 2000


def test_the_base_is_a_preset_or_a_config_file_beside_the_spec(tmp_path):
    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "base.toml").write_text("[control]\nmu = 0.004\n[plant]\nmodel = \"exact\"\n")
    spec = write_spec(tmp_path / "conf" / "s.toml", '[base]\nconfig = "base.toml"\nset = {"sim.periods" = 7}\n'
                                                    '[axes]\n"sim.seed" = [1, 2]\n')
    p = expand(read_spec(spec))[1]
    assert (p.config["control.mu"], p.config["sim.periods"], p.config["sim.seed"]) == (0.004, 7, 2)
    step = expand(spec_from_dict({"base": {"config": "paper-step"}}))
    assert len(step) == 1 and step[0].config["reference.offset"] == 1.0


def test_record_names_points_by_number_or_by_axis_values():
    points = points_of(record=[0, {"sim.seed": 3}], axes={"control.mu": [0.001, 0.002], "sim.seed": [2, 3]})
    assert [p.index for p in points if p.record] == [0, 1, 3]


def test_the_hash_is_of_the_resolved_values_only():
    a = resolve("paper", overrides={"plant.model": "exact", "control.mu": 0.002})
    b = resolve(None, overrides=dict(reversed(list(a.values.items()))), source="elsewhere")
    assert config_hash(a) == config_hash(b)                           # dict order and source do not count
    assert config_hash(a.replace(**{"control.mu": 0.0020000001})) != config_hash(a)
    # a value written as 2 or 2.0 resolves to one configuration
    assert config_hash(a.replace(**{"sim.period": 2})) == config_hash(a.replace(**{"sim.period": 2.0}))


def test_the_hash_covers_the_contents_of_a_named_file(tmp_path):
    fmu = tmp_path / "p.fmu"
    fmu.write_bytes(b"one")
    cfg = resolve("paper", overrides={"plant.fmu": str(fmu)})
    h = config_hash(cfg)
    fmu.write_bytes(b"two")
    assert config_hash(cfg) != h


@pytest.mark.parametrize("data, words", [
    ({"axes": {"control.muu": [1, 2]}}, ["s.toml", "[axes]", "axis 'control.muu'", "did you mean control.mu"]),
    ({"axes": {"control": {"muu": {"linspace": [1, 2, 3]}}}}, ["axis 'control.muu'", "unknown configuration key"]),
    ({"axes": {"control.mu": []}}, ["axis 'control.mu' has no values"]),
    ({"axes": {"control.mu": [0.1, -1]}}, ["axis 'control.mu', value 2 of 2 (-1)", "control.mu = -1.0: must be > 0"]),
    ({"axes": {"control.mu": 0.1}}, ["axis 'control.mu' = 0.1", "linspace", "a single value belongs in [base] set"]),
    ({"axes": {"control.mu": {"logspace": [-4, -1, 4]}}}, ["axis 'control.mu'", "values, not exponents"]),
    ({"axes": {"control.mu": {"linspace": [0.1, 1]}}}, ["axis 'control.mu'", "[a, b, n]"]),
    ({"axes": {"control.mu": {"geomspace": [0.1, 1, 3]}}}, ["axis 'control.mu' = {'geomspace'", "logspace"]),
    ({"axes": {"sim.seed": {"range": [5, 1]}}}, ["axis 'sim.seed'", "is empty"]),
    ({"axes": {"control.iterations": {"linspace": [5, 10, 3]}}},
     ["axis 'control.iterations', value 2 of 3 (7.5)", "expected an integer"]),
    ({"zip": [{"control.mu": [0.1, 0.2], "sim.seed": [1, 2, 3]}]},
     ["[[zip]] 1", "axis 'sim.seed' has 3 values but 'control.mu' has 2", "equal lengths"]),
    ({"axes": {"sim.seed": [1]}, "zip": [{"sim.seed": [2]}]}, ["'sim.seed' is an axis in [axes] and in [[zip]] 1"]),
    ({"axes": {"control.samples": [30, 120]}},
     ["point 1 (control.samples = 120; points 0..1)", "K must be ≤ N", "(axis 'control.samples')"]),
    ({"axes": {"basis.harmonics": [10, 50], "control.samples": [30]}},
     ["point 0 (basis.harmonics = 10, control.samples = 30", "(axes 'basis.harmonics', 'control.samples')"]),
    ({"axes": {"control.samples": [200, 300]}}, ["point 0", "(and 1 more points fail)"]),
    ({"axes": {"control.mu": [0.1, 0.1]}},
     ["points 0 (control.mu = 0.1) and 1 (control.mu = 0.1)", "same configuration"]),
    ({"axes": {"plant.fmu": ["missing.fmu"]}, "base": {"set": {}}}, ["axis 'plant.fmu'", "no such file"]),
    ({"axis": {"control.mu": [0.1]}}, ["unknown entry 'axis'"]),
    ({"record": [5], "axes": {"control.mu": [0.1]}}, ["record[0] = 5", "no such point"]),
    ({"record": [{"control.mu": 0.3}], "axes": {"control.mu": [0.1]}}, ["record[0]", "matches no point"]),
    ({"record": [{"sim.seed": 1}], "axes": {"control.mu": [0.1]}}, ["'sim.seed' is not an axis"]),
    ({"base": {"config": "nope"}}, ["[base]", "config = 'nope'", "neither a preset"]),
    ({"base": {"set": {"control.mu": -1}}}, ["[base]", "control.mu = -1.0: must be > 0"]),
    ({"base": {"sets": {}}}, ["[base] 'sets'"]),
])
def test_a_bad_spec_is_one_clear_error(data, words):
    spec = {**BASE, **data}
    with pytest.raises(SpecError) as err:
        expand(spec_from_dict(spec, origin="s.toml"))
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_a_spec_that_is_not_toml_or_missing(tmp_path):
    with pytest.raises(SpecError, match="does not exist"):
        read_spec(tmp_path / "none.toml")
    with pytest.raises(SpecError, match="not valid TOML"):
        read_spec(write_spec(tmp_path / "bad.toml", "[axes\n"))
