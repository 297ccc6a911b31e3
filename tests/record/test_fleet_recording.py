"""A fleet's recording (cosim/record/fleet.py): one file, a tree per loop whose times sit at its phase on the
fleet's clock, and a medium timeline that is the medium's own (every frame, every collision, every discard),
read back from the file; a fleet that stops half-way keeps what its loops completed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import fleet
from cosim.record.fleet import FleetRecorder, labels
from cosim.record.readback import read_back


def spec_of(medium: dict, loops: list[dict]) -> fleet.FleetSpec:
    return fleet.parse({"name": "rec", "medium": medium, "loop": loops}, "test.toml")


def column(path, entity: str, name: str) -> np.ndarray:
    """Every non-static row of ``entity``'s column ``name`` (times in seconds) from the file."""
    from rerun.chunk import RrdReader
    reader = RrdReader(path)
    out = []
    for chunk in reader.stream(store=reader.recordings()[0]):
        if chunk.entity_path.lstrip("/") == entity and not chunk.is_static:
            col = chunk.to_record_batch().column(name).to_pylist()
            out += [v.total_seconds() if hasattr(v, "total_seconds") else v for v in col]
    return np.array(out, dtype=object)


def record(spec, tmp_path, **kw):
    path = tmp_path / "fleet.rrd"
    with FleetRecorder(path, spec, **kw) as rec:
        fr = fleet.run(spec, alone=False, hook=rec.hook)
        rec.finish(fr)
    return fr, path


@pytest.mark.parametrize("process", [True, False])
def test_every_loop_has_its_tree_on_the_fleets_clock_and_the_medium_its_timeline(tmp_path, process):
    periods = 12
    loops = [{"name": "a", "set": {"plant.model": "exact", "sim.seed": 1, "sim.periods": periods}},
             {"name": "b/2", "set": {"plant.model": "exact", "sim.seed": 2, "sim.periods": periods}, "phase_s": 1.5},
             {"name": "c", "set": {"plant.model": "exact", "control.method": "l2", "sim.periods": periods},
              "phase_s": 0.25}]
    spec = spec_of({"kind": "csma", "rate_bps": 5000, "slot_s": 0.002}, loops)
    fr, path = record(spec, tmp_path, process=process)
    got = read_back(path)
    assert got["footer"] and got["blueprint"] and {"sim_time", "period"} <= set(got["timelines"])
    ents = got["entities"]
    T = 2 * math.pi
    for lp, label in zip(spec.loops, ("a", "b_2", "c")):
        scope = f"loops/{label}"
        for e in ("signals/y", "signals/r", "signals/u", "coefficients/theta", "metrics/nonzeros", "link/wire_bits",
                  "run/config", "run/summary"):
            assert f"{scope}/{e}" in ents, f"{scope}/{e}"
        assert ents[f"{scope}/metrics/nonzeros"]["rows"] == periods
        t = column(path, f"{scope}/metrics/nonzeros", "sim_time").astype(float)
        assert np.allclose(np.sort(t), lp.phase_s + T * np.arange(periods), rtol=0, atol=1e-9)
        ty = column(path, f"{scope}/signals/y", "sim_time").astype(float)
        assert ty.min() == pytest.approx(lp.phase_s, abs=1e-9) and ty.max() == pytest.approx(lp.phase_s + periods * T)
        assert got["texts"][f"{scope}/run/summary"].startswith(f"# verdict: **{fr.results[lp.index].verdict}**")
    tl = fr.medium.timeline()
    assert ents["medium/frames"]["rows"] == len(tl)
    for i, label in enumerate(("a", "b_2", "c")):                # a lane: 1 + 4 points per frame on the wire
        started = sum(1 for f in tl if f.station == i and f.t_start is not None)
        assert ents[f"medium/lanes/{label}"]["rows"] == 1 + 4 * started
        arrived = sum(1 for f in tl if f.station == i and f.t_arrival is not None)
        assert ents[f"medium/delay/{label}"]["rows"] == arrived
    collisions = sum(len(f.collisions) for f in tl)
    assert collisions > 0 and ents["medium/collisions"]["rows"] == collisions
    assert sorted(column(path, "medium/collisions", "sim_time").astype(float)) == \
        pytest.approx(sorted(c for f in tl for c in f.collisions), abs=1e-9)
    verdicts = ", ".join(f"{n} {v}" for v, n in fleet.summary(fr)["verdicts"].items())
    assert got["texts"]["fleet/log"] == f"fleet ended: {verdicts}"
    assert got["texts"]["fleet/summary"].startswith("# fleet rec\n\n```\ncosim fleet rec: 3 loops on csma at 5000 bit/s")


def test_discards_are_marked_where_the_medium_discarded(tmp_path):
    loops = [{"set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 8}} for s in (1, 2)]
    fr, path = record(spec_of({"kind": "try_once_discard", "rate_bps": 5000, "slot_s": 0.002}, loops), tmp_path)
    discarded = [f.t_sent for f in fr.medium.timeline() if f.cause == "discarded"]
    assert discarded and sorted(column(path, "medium/discarded", "sim_time").astype(float)) == \
        pytest.approx(sorted(discarded), abs=1e-9)


def test_a_fleet_that_stops_half_way_keeps_what_its_loops_completed(tmp_path):
    loops = [{"name": n, "set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 30}}
             for n, s in (("x", 1), ("y", 2))]
    spec = spec_of({"kind": "shared_fifo", "rate_bps": 8000}, loops)
    path = tmp_path / "fleet.rrd"
    with pytest.raises(RuntimeError, match="period 7"):
        with FleetRecorder(path, spec, flush_every=50) as rec:
            def hook(lp, channel):
                inner = rec.hook(lp, channel)

                def on_period(k, result):
                    inner(k, result)
                    if lp.index == 1 and k == 7:
                        raise RuntimeError("stopped at period 7")
                return on_period
            fleet.run(spec, alone=False, hook=hook)
    got = read_back(path)
    assert got["footer"]
    assert got["entities"]["loops/y/metrics/nonzeros"]["rows"] == 8          # periods 0..7, all of them
    assert got["entities"]["loops/x/metrics/nonzeros"]["rows"] >= 8
    assert got["texts"]["fleet/log"] == "fleet stopped: RuntimeError: stopped at period 7"


def test_labels_are_entity_safe_and_unique():
    assert labels(["a b", "a/b", "ok-1", "", "ok-1"]) == ["a_b", "a_b_1", "ok-1", "loop3", "ok-1_4"]


def test_the_command_writes_the_recording_and_can_skip_it(tmp_path, capsys):
    from cosim.cli import main
    spec = tmp_path / "f.toml"
    spec.write_text('[medium]\nkind = "shared_fifo"\nrate_bps = 8000\n[[loop]]\nname = "one"\n'
                    'set = {"plant.model" = "exact", "sim.periods" = 5}\n')
    assert main(["fleet", str(spec), "--out", str(tmp_path / "a"), "--quiet", "--no-alone"]) == 0
    assert "fleet.rrd" in capsys.readouterr().out
    got = read_back(tmp_path / "a" / "fleet.rrd")
    assert got["texts"]["fleet/spec"] == spec.read_text() and "loops/one/signals/y" in got["entities"]
    assert main(["fleet", str(spec), "--out", str(tmp_path / "b"), "--quiet", "--no-alone", "--no-rerun"]) == 0
    assert not (tmp_path / "b" / "fleet.rrd").exists() and (tmp_path / "b" / "summary.json").exists()
