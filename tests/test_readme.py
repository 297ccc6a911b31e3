"""README.md says what the code gives: the first run's printout and the paragraph after it are recomputed,
and every number of the reproduction section is read from the generated report (``docs/reproduction.json``,
written with ``docs/reproduction.md`` by ``cosim reproduce``) or recomputed. A sentence here is built from
the computed values and must appear in README.md verbatim, so the README cannot go stale silently."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = re.sub(r"\s+", " ", (ROOT / "README.md").read_text())      # sentences may wrap anywhere
REPORT = json.loads((ROOT / "docs" / "reproduction.json").read_text())


def cell(reading: str, claim: str) -> dict:
    return REPORT["readings"][reading]["cells"][claim]


def says(sentence: str) -> None:
    assert re.sub(r"\s+", " ", sentence) in README, f"README.md does not say: {sentence!r}"


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """`make run` = `cosim run paper --out out/paper`: its printout and its result."""
    import contextlib
    import io

    from cosim.cli import main
    from cosim.config import resolve
    from cosim.loop import run
    out = tmp_path_factory.mktemp("paper")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["run", "paper", "--out", str(out)]) == 0
    return buf.getvalue().replace(str(out), "out/paper"), run(resolve("paper"))


def test_the_first_run_printout_is_what_cosim_run_prints(first_run):
    printed, _ = first_run
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```\ncosim run paper:", 1)[1].split("```", 1)[0]
    want = ("cosim run paper:" + block).strip().splitlines()
    got = printed.strip().splitlines()
    timing = re.compile(r"(controller\s+)\S+( µs median per period)")
    assert [timing.sub(r"\1...\2", g) for g in got] == want


def test_the_paragraph_after_the_first_run(first_run):
    _, res = first_run
    nz = [int(n) for n in res.nonzeros]
    cols = res.extra["period_columns"]
    S = 2 * res.config.n_coeffs - 1
    k0 = next(k for k in range(len(nz)) if all(n <= 9 for n in nz[k:]))        # dense start-up periods
    typical = max(set(nz[k0:]), key=nz[k0:].count)
    others = [k for k in range(k0, len(nz)) if nz[k] != typical]
    says(f"The first {['', 'one', 'two', 'three'][k0]} periods are dense ("
         + " and ".join(map(str, nz[:k0])) + f" of {S} parts nonzero")
    says(f"from k = {k0} on θ[k] has {typical} nonzero parts")
    says(f"in all but {len(others)} periods (" + " and ".join(
        f"{nz[k]} at k = {k}" if i == 0 else f"k = {k}" for i, k in enumerate(others)) + ")")
    bits = {cols["payload_bits"][k] for k in range(k0, len(nz)) if nz[k] == typical}
    frames = sorted({cols["frame_bytes"][k] for k in range(k0, len(nz)) if nz[k] == typical})
    assert len(bits) == 1
    says(f"costs {bits.pop()} payload bits (float32 values), one MAVLink frame of "
         + " or ".join(map(str, frames)) + " bytes")


def test_the_reading_table_quotes_the_report():
    cold = cell("start cold", "2")["text"]
    says(f"a cold start stays dense ({cold} parts nonzero at k = 50, {len(REPORT['seeds'])} seeds)")
    open_, closed = (cell(r, "4")["values"]["crossings"] for r in ("preset", "grid closed"))
    says(f"with `open` the L2 loop loses stability at μ₂ ≈ {open_[0]:.2g}")
    says(f"`closed` gives {closed[0]:.2g}")
    says(f"the RMS is then smallest at the paper's μ ≈ {cell('preset', '1')['values']['argmin']:g} "
         f"(as written: at μ ≈ {cell('cost sum', '1')['values']['argmin']:g}) and the L2 boundary stays at "
         f"{open_[0]:.2g} (`integral` moves it to {cell('cost integral', '4')['values']['crossings'][0]:.2g})")


def test_the_reproduction_paragraph_quotes_the_report():
    holds = {c: cell("preset", c)["holds"] for c in ("1", "2", "4", "6a", "6b", "6c", "7")}
    assert all(holds.values()), holds            # "... all hold"
    says("With the preset, the optimal μ ≈ 0.002, the 8 nonzeros at k = 50, the L2 boundary at 0.0005, ℓ1 beating "
         "truncated L2 and the sparse step response all hold.")
    # the mixed reading: under each consistent scaling claims 1 and 4 are not both reproduced
    for r in ("cost sum", "cost integral"):
        assert not (cell(r, "1")["holds"] and cell(r, "4")["holds"]), r
    says("under one consistent scaling of both laws (`sum` or `integral`) the optimal μ ≈ 0.002 and the L2 "
         "boundary at 0.0005 do not hold together")
    ref = cell("preset", "3")["values"]["nonzeros"]
    assert not any(REPORT["readings"][r]["cells"]["3"]["holds"] for r in REPORT["readings"])
    says(f"‖r_k‖₀ = 8 (the reference has {ref} nonzero coefficients")
    l2 = cell("preset", "1b")["values"]
    says(f"(it is the smallest stable one; the RMS is lower at {l2['argmin']:g})")
    assert l2["smallest_stable"] == 0.0005


def test_the_stability_crossings_quoted_are_computed():
    from cosim.config import resolve
    from cosim.studies.stability.l2 import L2LoopMap, critical_mu2
    got = {}
    for name, over in (("closed", {"basis.grid": "closed"}), ("open", {}), ("ideal", {"dac.kind": "ideal"})):
        got[name] = critical_mu2(L2LoopMap(resolve("paper", overrides={"plant.model": "exact", **over})))[0]
    # 1e-9: the bisection's every sign decision has |ρ − 1| ≥ 6e-8 against ~1e-15 of rounding across BLAS
    # kernels, so another CPU takes the same steps; the quoted 3 digits sit ≥ 1e-3 from a rounding boundary
    assert np.isclose(got["open"], cell("preset", "4")["values"]["crossings"][0], rtol=1e-9)
    says(f"(preset, FOH at L = 800: closed {got['closed']:.3g}, open {got['open']:.3g}; ideal DAC: {got['ideal']:.3g})")


def test_the_report_files_agree():
    """docs/reproduction.md shows the cells of docs/reproduction.json (one `cosim reproduce` wrote both)."""
    md = (ROOT / "docs" / "reproduction.md").read_text()
    for reading, r in REPORT["readings"].items():
        for claim, c in r["cells"].items():
            assert c["text"] in md, (reading, claim)
    assert " s (CPython" not in md and "runs in" not in md          # no run time in the compared report


def test_the_report_words_match_its_numbers():
    """The report's sentences around the product table and the mixed reading say what its cells say."""
    md = re.sub(r"\s+", " ", (ROOT / "docs" / "reproduction.md").read_text())
    product = REPORT["product"]
    never = [c for c in product[0]["holds"] if not any(p["holds"][c] for p in product)]
    text = ("Claim " if len(never) == 1 else "Claims ") + (", ".join(never[:-1]) + " and " if len(never) > 1 else "") \
        + never[-1] + (" holds" if len(never) == 1 else " hold") + " under no combination."
    assert text in md
    assert "(`control.cost_scale = nyquist`, `control.step = bound`)" in md
    warm_rows = [p for p in product if p["overrides"]["control.start"] == "warm"]
    assert all(p["holds"]["1"] for p in warm_rows) and "1" not in never     # the old caption said it failed
    for r in ("cost sum", "cost integral"):
        c1, c4 = cell(r, "1"), cell(r, "4")
        assert f"optimal μ {c1['values']['argmin']:g} {'✓' if c1['holds'] else '✗'}" in md
        assert f"L2 boundary {c4['values']['crossings'][0]:.3g} {'✓' if c4['holds'] else '✗'}" in md
    assert "Under a scaling that treats both laws alike (*cost sum*, *cost integral*) the two claims do not hold " \
           "together." in md
    assert f"over the n = {len(REPORT['seeds'])} seed(s), the population standard deviation (ddof = 0" in md


def test_the_fleet_example_prints_what_the_readme_shows(tmp_path):
    """README's three-loop block is what `cosim fleet docs/fleet/three_loops.toml --out out/fleet` prints."""
    import contextlib
    import io

    from cosim.cli import main
    out = tmp_path / "fleet"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(["fleet", str(ROOT / "docs" / "fleet" / "three_loops.toml"), "--out", str(out), "--quiet"])
    got = buf.getvalue().replace(str(out), "out/fleet").strip().splitlines()
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```\ncosim fleet three loops:", 1)[1].split("```", 1)[0]
    assert got == ("cosim fleet three loops:" + block).strip().splitlines()
    rel = [float(line.split()[5]) for line in got[2:5]]
    says(f"which costs each loop {round(100 * (min(rel) - 1))}–{round(100 * (max(rel) - 1))} % of RMS here")
    import csv
    frames = list(csv.DictReader((out / "medium.csv").open()))
    queued = [f for f in frames if float(f["queueing_s"]) > 0]
    says(f"({len(queued)} of the {len(frames)} frames waited for the line, each of them a later fragment of a θ "
         "behind its own first)")
    for f in queued:      # the frame just before it on the line is its loop's, sent at the same instant
        before = frames[int(f["frame"]) - 1]
        assert f["direction"] == "control" and (before["loop"], before["sent_s"]) == (f["loop"], f["sent_s"])


def test_what_a_kept_trace_costs_is_measured():
    """keep="traces": the arrays of one period's PeriodTrace, counted from a run (not a guess)."""
    from cosim.config import resolve
    from cosim.loop import run
    res = run(resolve("paper", overrides={"plant.model": "exact", "sim.periods": 3}), keep="traces")
    tr = res.traces[-1]
    kept = sum(a.nbytes for a in (tr.y, tr.u, tr.u_left, tr.y_extra) if a is not None)
    L = res.config["sim.steps_per_period"]
    says(f"({kept / 1000:.1f} KB of arrays per period at L = {L}: y, u and u's left limits, {L + 1} doubles each)")


def test_the_mavlogdump_lines_are_what_it_prints(tmp_path):
    """README's mavlogdump block: pymavlink's mavlogdump.py on `cosim run --set sim.periods=3 --capture`."""
    import subprocess
    import sys

    from channel.dialect.tools import install
    from cosim.cli import main
    install()
    cap = tmp_path / "capture"
    assert main(["run", "--set", "sim.periods=3", "--no-rerun", "--quiet", "--out", str(tmp_path / "run"),
                 "--capture", str(cap)]) == 0
    script = Path(sys.executable).parent / "mavlogdump.py"
    got = subprocess.run([sys.executable, str(script), "--dialect", "cosim_ncs", "--types",
                          "SPARSE_CONTROL,PLANT_STATE", str(cap / "control_sent.tlog")],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    text = (ROOT / "README.md").read_text()
    block = text.split("The second command prints, per frame (cut here after the first fields):\n\n```\n", 1)[1]
    shown = block.split("```", 1)[0].strip().splitlines()
    assert len(shown) == len(got) == 3
    for s, g in zip(shown, got):
        assert s.endswith(", …") and g.startswith(s[:-len(" …")])


def test_the_bits_of_theta_50_are_what_cosim_frame_explain_prints(capsys):
    import re as _re

    from cosim.cli import main
    assert main(["frame", "--explain"]) == 0
    text = capsys.readouterr().out
    payload = int(text.split("payload ")[1].split(" bits")[0])
    summary = next(line for line in text.splitlines() if "bits in" in line and "header 80" in line)
    total_bits, frame_bytes = (int(v) for v in _re.match(r"\s*(\d+) bits in (\d+) bytes", summary).groups())
    index = next(line for line in text.splitlines() if "  index  " in line and "enumerative rank" in line)
    index_bits = int(index.split()[1])
    values = [line for line in text.splitlines() if "  value  " in line]
    js = sorted({int(v.split("j=")[1].split()[0]) for v in values})
    coding = values[0].split("(")[1].split(")")[0]
    says(f"θ[50] of the paper run takes {payload} payload bits, an {index_bits}-bit enumerative rank and "
         f"{len(values)} {coding} values (Re and Im of θ_{js[0]} and θ_{js[1]}), in a {frame_bytes}-byte frame "
         f"whose other {total_bits - payload} bits are MAVLink's header, the message's fields, padding and CRC")


def test_the_exit_statuses_are_the_code_s():
    from cosim.exits import EXIT_HELP
    says(EXIT_HELP)


def test_the_benchmark_paragraph_names_the_machine_of_the_figures_it_links():
    """README links docs/bench.md (written by a full ``tools/bench.py`` run) instead of quoting figures, and the
    machine it names is the one at the head of that file."""
    text = (ROOT / "docs" / "bench.md").read_text()
    head = re.search(r"on (\d{4}-\d\d-\d\d), on ([^,]+), (\d+) cores", text)
    assert head, "docs/bench.md has no head naming its date and machine"
    says(f"[docs/bench.md](docs/bench.md), measured on {head.group(2)} ({head.group(3)} cores) on {head.group(1)}")
    assert "```" in text and "fixed cost of a period" in text and "figures written" not in text
