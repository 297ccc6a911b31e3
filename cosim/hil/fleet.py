"""``cosim hil --fleet SPEC.toml``: a fleet's loops as separate processes whose frames all cross one medium.

Process layout: for each loop, its own plant node and its own controller node — the processes ``cosim hil``
runs for one loop (``cosim.hil.nodes``), unchanged — and one medium forwarder
(``channel.medium_forwarder.MediumForwarder``, a thread of this process) that every frame of every loop
crosses, state and control, under the spec's medium rules in wall-clock time.  One controller process per
loop rather than one holding them all: each loop's controller computes on its own schedule as it would on
its own hardware (one process would serialise the loops' FISTA solves and let one loop's compute delay the
others' frames, which is the process's artefact, not the medium's), a node that fails or is killed takes
only its own loop with it, and every node keeps the checks a single loop's nodes have.  A fleet of N loops
is 2N node processes.

Each loop signs with a key of its own (its ``channel.signing_key_file``'s, else a fresh random one), so one
loop's compromised node cannot forge another loop's frames; ``--insecure`` sends unsigned.  Each node
accepts only its peer's address (the forwarder's send socket for that loop and direction), and the
forwarder accepts on each loop's sockets only that loop's sender.

Time: the medium's clock starts at the fleet's origin m0; loop i's nodes start their periods at
m0 + phase_i / s (s = ``hil.time_scale``), so on the medium's clock loop i's period k starts at phase_i + kT_i,
as in ``cosim fleet``.  Files: ``DIR/loops/<label>/`` holds each loop's run directory as ``cosim hil``
writes it (records, summary.json, periods.csv); ``DIR/summary.json``, ``loops.csv``, ``medium.csv``,
``medium.png`` and ``fleet.rrd`` are the fleet's, as ``cosim fleet`` writes them, with ``summary["hil"]``
per loop (deadline misses, latency, problems).  The verdict checks every node of every loop as ``cosim hil``
does (``cosim.hil.orchestrator.assemble``).

Not here: ``medium.kind = "try_once_discard"`` (its decisions need each loop's sensed error, which the
forwarder does not read from the frames) and ``"private"`` (that is ``cosim hil`` once per loop).
"""
from __future__ import annotations

import gc
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from ..fleet import FleetResult, FleetSpec, FleetSpecError
from ..loop import run as run_alone
from .orchestrator import (HOST, HilError, _wait_ready, assemble, node_arguments, release, signing_key, start_node,
                           stop_all, write_whole)


def check(spec: FleetSpec, settings: list[dict[str, Any]]) -> None:
    """What a HIL fleet cannot run, before anything starts (``FleetSpecError`` naming the key)."""
    kind = spec.medium.get("kind", "shared_fifo")
    if kind == "private":
        raise FleetSpecError(f"{spec.origin}: medium.kind = 'private': a HIL fleet shares one medium; run each loop "
                             "with `cosim hil` for private links")
    if kind == "try_once_discard":
        raise FleetSpecError(f"{spec.origin}: medium.kind = 'try_once_discard' decides by each loop's sensed error, "
                             "which the HIL forwarder cannot read from the frames; use `cosim fleet` for it")
    scales = {hs["time_scale"] for hs in settings}
    if len(scales) > 1:
        raise FleetSpecError(f"{spec.origin}: the loops' hil.time_scale differ ({sorted(scales)}): the medium "
                             "runs on one clock; give --time-scale or one hil.time_scale for every loop")
    for lp in spec.loops:
        if lp.config["control.delay_compensation"] == "measured":
            raise FleetSpecError(f"{spec.origin}: [[loop]] {lp.index}: control.delay_compensation = 'measured' needs "
                                 "the actuation delays, which a HIL controller node does not receive; use 'fixed'")


def run_hil_fleet(spec: FleetSpec, out: Path, settings: list[dict[str, Any]], quiet: bool = False, stderr=None,
                  alone: bool = True) -> FleetResult:
    """Run the fleet's 2N nodes through one medium forwarder (module docstring); ``settings``: each loop's
    hil.* values (``cosim.hil.orchestrator.hil_settings``).  Returns the FleetResult; the files are
    written by ``cosim.cli.fleet.write_fleet``."""
    from channel.medium_forwarder import MediumForwarder, Station
    from .transport import bind_udp
    from ..assemble import make_channel
    from ..record.files import write_run
    from ..record.fleet import labels
    check(spec, settings)
    scale = settings[0]["time_scale"]
    dirs = [out / "loops" / label for label in labels([lp.name for lp in spec.loops])]
    socks, procs, stations, keys = [], [], [], []
    fwd = None
    interrupted = frozen = False
    info: list[dict[str, Any]] = [{} for _ in spec.loops]
    t_start = time.perf_counter()
    try:
        for lp, d in zip(spec.loops, dirs):
            d.mkdir(parents=True, exist_ok=True)
            for name in ("plant.jsonl", "controller.jsonl"):
                (d / name).unlink(missing_ok=True)
            (d / "config.json").write_text(json.dumps(lp.config.values, indent=1))
            keys.append(signing_key(lp.config, bool(settings[lp.index].get("insecure"))))
            plant_sock = bind_udp((HOST, 0), f"[[loop]] {lp.index} plant")
            ctrl_sock = bind_udp((HOST, 0), f"[[loop]] {lp.index} controller")
            socks += [plant_sock, ctrl_sock]
            ch = make_channel(lp.config)
            stations.append(Station(state_from=plant_sock.getsockname(), state_to=ctrl_sock.getsockname(),
                                    control_from=ctrl_sock.getsockname(), control_to=plant_sock.getsockname(),
                                    state_deadline_s=ch.state_deadline_s, control_deadline_s=ch.deadline_s))
        try:
            fwd = MediumForwarder(spec.medium_config(), stations, time_scale=scale)
        except ValueError as err:
            raise FleetSpecError(f"{spec.origin}: {err}") from None
        for lp, d in zip(spec.loops, dirs):
            i, hs = lp.index, settings[lp.index]
            common = node_arguments(d / "config.json", hs)
            state_src, control_src = fwd.source_address(i, "state"), fwd.source_address(i, "control")
            state_dst, control_dst = fwd.address(i, "state"), fwd.address(i, "control")
            ctrl = start_node("controller", socks[2 * i + 1], common,
                              ["--control-to", f"{HOST}:{control_dst[1]}", "--peer", f"{HOST}:{state_src[1]}",
                               "--records", str(d / "controller.jsonl")], keys[i], stderr)
            procs.append(ctrl)
            plant = start_node("plant", socks[2 * i], common,
                               ["--state-to", f"{HOST}:{state_dst[1]}", "--peer", f"{HOST}:{control_src[1]}",
                                "--records", str(d / "plant.jsonl")], keys[i], stderr)
            procs.append(plant)
            info[i].update(plant=f"{HOST}:{stations[i].control_to[1]}", controller=f"{HOST}:{stations[i].state_to[1]}",
                           link=f"{HOST}:{control_dst[1]}", signed=keys[i] is not None,
                           pids={"controller": ctrl.pid, "plant": plant.pid})
            write_whole(d / "pids.json", json.dumps(info[i]["pids"]))
        write_whole(out / "pids.json", json.dumps([x["pids"] for x in info]))
        for s in socks:                              # the children hold them now
            s.close()
        socks.clear()
        for i, lp in enumerate(spec.loops):
            _wait_ready(procs[2 * i], f"[[loop]] {i} controller", settings[i]["startup_timeout_s"])
            _wait_ready(procs[2 * i + 1], f"[[loop]] {i} plant", settings[i]["startup_timeout_s"])
        gc.collect()                                 # the forwarder is a thread here: no full collections
        gc.freeze()                                  # stopping it mid-run (cosim.hil.orchestrator)
        frozen = True
        m0 = time.monotonic() + 0.05
        fwd.start(m0)
        for i, lp in enumerate(spec.loops):
            release(procs[2 * i:2 * i + 2], m0 + lp.phase_s / scale)
        end_s = max(lp.phase_s + lp.config["sim.periods"] * lp.config["sim.period"] for lp in spec.loops)
        if not quiet:
            print(f"cosim hil --fleet {spec.name}: {len(spec.loops)} loops, {len(procs)} node processes, one "
                  f"{spec.medium.get('kind', 'shared_fifo')} medium forwarder, time scale {scale:g} "
                  f"(≈ {end_s / scale:.1f} s)", file=sys.stderr, flush=True)
        limit = time.monotonic() + end_s / scale * 2 + 30
        for i, lp in enumerate(spec.loops):
            try:
                procs[2 * i + 1].wait(max(0.0, limit - time.monotonic()))
            except subprocess.TimeoutExpired:
                info[i]["timeout"] = f"the plant of [[loop]] {i} did not finish within {end_s / scale * 2 + 30:.0f} s"
    except KeyboardInterrupt:
        interrupted = True
    except (OSError, ValueError) as err:
        raise HilError(str(err)) from None
    finally:
        stop_all(procs)
        for s in socks:
            s.close()
        if fwd is not None:
            for i in range(len(stations)):
                info[i]["forwarders"] = [_direction_stats(fwd.stats(i, "control")),
                                         _direction_stats(fwd.stats(i, "state"))]
            try:
                fwd.close()
            except TimeoutError:
                pass
        for i in range(len(procs) // 2):
            info[i]["exit_codes"] = {"controller": procs[2 * i].returncode, "plant": procs[2 * i + 1].returncode}
        if frozen:
            gc.unfreeze()
    results = []
    for lp, d in zip(spec.loops, dirs):
        i = lp.index
        if fwd is not None and fwd.error:
            info[i]["timeout"] = f"the medium forwarder stopped: {fwd.error}"
        r = assemble(lp.config, d, scale, settings[i], info[i], interrupted)
        r.wall_s = time.perf_counter() - t_start
        write_run(r, d)
        results.append(r)
    fr = FleetResult(spec, results, medium=fwd.medium if fwd is not None else None)
    if alone:
        fr.alone = [run_alone(lp.config, keep="scalars") for lp in spec.loops]
    fr.wall_s = time.perf_counter() - t_start
    return fr


def _direction_stats(s) -> dict[str, Any]:
    """A direction's counters in the shape of ``cosim.hil.orchestrator._fwd_stats`` (its frame accounts)."""
    return {"received": s.received, "forwarded": s.forwarded, "send_errors": s.send_errors,
            "max_late_s": s.max_late_s, "foreign": s.foreign, "dropped_full": s.dropped_full, "link": s.port}


def hil_rows(fr: FleetResult) -> list[dict[str, Any]]:
    """Per loop what its nodes met: deadline misses, round-trip latency, the problems the verdict names."""
    rows = []
    for lp, r in zip(fr.spec.loops, fr.results):
        h = r.extra.get("hil", {})
        lat = h.get("latency_s", {})
        rows.append({"loop": lp.index, "name": lp.name, "verdict": r.verdict, "periods": h.get("periods"),
                     "deadline_misses": h.get("deadline_misses"), "latency_median_s": lat.get("median"),
                     "latency_p99_s": lat.get("p99"), "signed": h.get("signed"),
                     "frames_balanced": h.get("frames", {}).get("balanced"), "problems": h.get("problems", [])})
    return rows


def exit_code(fr: FleetResult) -> int:
    """The exit status of the worst loop's verdict (``cosim.exits.EXIT_CODES``); a loop that did not reach
    its last period counts as failed."""
    from ..exits import exit_status
    verdicts = [r.verdict if r.verdict == "interrupted" or r.extra.get("hil", {}).get("periods") ==
                lp.config["sim.periods"] else "failed" for lp, r in zip(fr.spec.loops, fr.results)]
    return exit_status(verdicts)
