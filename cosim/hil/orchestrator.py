"""``cosim node plant|controller`` and ``cosim hil``: the closed loop as separate processes over UDP.

    cosim node plant      [CONFIG] [--set ...] --listen 127.0.0.1:P --state-to 127.0.0.1:C [--time-scale S]
    cosim node controller [CONFIG] [--set ...] --listen 127.0.0.1:C --control-to 127.0.0.1:F [--time-scale S]
    cosim hil             [CONFIG] [--set ...] [--time-scale S] [--deadline S] [--out DIR] [--mirror HOST:PORT]

Wire (every datagram is exactly one MAVLink 2 frame of the ``cosim_ncs`` dialect)::

    plant ──PLANT_STATE(k, x[k])──────────────────────────────────────────► controller   (direct, or
    plant ◄──SPARSE_CONTROL fragments── UdpForwarder(channel.* link) ◄───── controller    hil.state_link
                                                                                           = forwarder)

``cosim hil`` binds every socket itself (ports from ``hil.*_port``; 0 = ephemeral), hands the nodes their
sockets as inherited file descriptors (so there is no race for a port), runs the link forwarder in a
thread, starts the controller and then the plant, and releases both with the plant's clock origin t0
once both are ready. It then waits for the plant, stops the controller, and assembles one ``Result``
from the nodes' records files (``plant.jsonl``, ``controller.jsonl`` in the run directory):
``summary.json`` and ``periods.csv`` as ``cosim run`` writes them, with ``summary["hil"]`` holding
deadline misses, latency median/p99, compute time, slack and the link counters. Ctrl-C stops every
process, keeps what was recorded and writes the result with verdict ``interrupted``. Timing and
robustness rules: ``cosim.hil.nodes``.

The wire is untrusted. Signing is on by default: a fresh random 32-byte key per run (or the key of
``channel.signing_key_file``), handed to each node through an inherited pipe, never written to disk or
a command line; ``--insecure`` runs unsigned. Each node accepts datagrams only from its peer's address
(the forwarder sends from a bound socket; the forwarder accepts only the controller's), so anything else
on the nodes' ports is counted ``foreign``. The verdict checks every node: a node that failed, vanished
or exited with an error makes the run ``failed``; a node's per-period errors, a controller that acted on
a state the plant did not send, a plant that applied a command the controller did not send, or frame
accounts that do not balance make it ``degraded`` — each with its reason in ``summary["hil"]["problems"]``.

Watching a run with standard tooling (``--mirror`` copies every datagram the plant sends or receives)::

    from channel.framing import install_mavutil_dialect
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:14550", dialect=install_mavutil_dialect())
    while True:
        msg = conn.recv_match(blocking=True)        # SPARSE_CONTROL / PLANT_STATE, decoded by pymavlink
        print(msg.get_type(), msg.k)

    cosim hil --set plant.model=exact --time-scale 10 --mirror 127.0.0.1:14550
"""
from __future__ import annotations

import gc
import json
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..children import environment, python
from ..config import SCHEMA, Config, Key
from ..plant.interface import PeriodTrace
from ..results import Result, Timing
from ..verdict import judge_run

HOST = "127.0.0.1"

# -- configuration keys: the hil.* entries of cosim.config.SCHEMA --------------------------------------
HIL_KEYS: dict[str, Key] = {k: v for k, v in SCHEMA.items() if k.startswith("hil.")}


def hil_settings(cfg: Config, flags: dict[str, Any]) -> dict[str, Any]:
    """hil.* values: command-line flag > config (file or ``--set hil.*``) > default."""
    out = {}
    for key, spec in HIL_KEYS.items():
        flag = flags.get(key)
        out[key.split(".", 1)[1]] = cfg[key] if flag is None else spec.check(key, flag)
    return out


# ---------------------------------------------------------------------------------------- orchestrator
class HilError(RuntimeError):
    """A setup failure of cosim hil (port in use, a node that did not start)."""


def _wait_ready(proc: subprocess.Popen, role: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if select.select([proc.stdout], [], [], 0.05)[0]:
            line = proc.stdout.readline()
            if line.startswith("READY"):
                return
            if not line:
                break
        if proc.poll() is not None:
            break
    raise HilError(f"the {role} node did not start (exit code {proc.poll()}); see its messages above")


def _stop(procs: list[subprocess.Popen], grace: float = 3.0) -> None:
    """SIGTERM, wait up to ``grace`` s, then SIGKILL; every child is reaped."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def signing_key(cfg: Config, insecure: bool) -> bytes | None:
    """The run's key: ``channel.signing_key_file``'s or the passphrase's, else a fresh random one; None when
    ``insecure``."""
    if insecure:
        return None
    from ..network.settings import signing_secret
    return signing_secret(cfg.values, "channel.") or os.urandom(32)


def write_whole(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file and a rename: a reader never sees it half-written."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def node_arguments(config_json: Path, hs: dict[str, Any]) -> list[str]:
    """What every node of a run is started with (its configuration, time scale, allowance, release on go)."""
    return ["--config-json", str(config_json), "--time-scale", repr(hs["time_scale"]), "--exit-with-parent",
            "--set", f"hil.peer_lost_periods={hs['peer_lost_periods']}", "--wait-go",
            "--deadline", repr(hs["deadline_s"])]


def start_node(role: str, sock, common: list[str], args: list[str], key: bytes | None, stderr=None
               ) -> subprocess.Popen:
    """``cosim node ROLE`` on the bound ``sock`` (inherited), its key through an inherited pipe (never on
    disk or a command line), or ``--insecure`` without one.  Its temporary files (an FMU's extraction) go to a
    directory of its own (``proc.temp_dir``), which ``stop_all`` removes: also when the node was killed."""
    import tempfile
    fds = [sock.fileno()]
    temp_dir = tempfile.mkdtemp(prefix=f"cosim-node-{role}-")
    if key is None:
        args = args + ["--insecure"]
    else:
        r, w = os.pipe()
        os.write(w, key)
        os.close(w)
        fds.append(r)
        args = args + ["--signing-key-fd", str(r)]
    try:
        proc = subprocess.Popen(python("-m", "cosim", "node", role, *common, "--listen-fd",
                                       str(sock.fileno()), *args), pass_fds=fds, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=stderr, text=True,
                                env=environment(PYTHONUNBUFFERED="1", TMPDIR=temp_dir),
                                start_new_session=True)
        proc.temp_dir = temp_dir
        return proc
    except BaseException:
        shutil.rmtree(temp_dir, ignore_errors=True)
        raise
    finally:
        for fd in fds[1:]:
            os.close(fd)


def release(procs: list[subprocess.Popen], t0: float) -> None:
    """Start the nodes' periods: the plant's clock origin ``t0`` (time.monotonic), known to both nodes."""
    for p in procs:
        p.stdin.write(f"go {t0!r}\n")
        p.stdin.flush()


def stop_all(procs: list[subprocess.Popen]) -> None:
    """Stop every node (a second Ctrl-C kills at once) and close their pipes."""
    try:
        _stop(procs)
    except KeyboardInterrupt:
        for p in procs:
            p.kill()
            p.wait()
    for p in procs:
        if getattr(p, "temp_dir", None):
            shutil.rmtree(p.temp_dir, ignore_errors=True)
        for stream in (p.stdin, p.stdout):
            if stream:
                stream.close()


def run_hil(cfg: Config, out: Path, hs: dict[str, Any], mirror: str | None = None, quiet: bool = False,
            stderr=None, record: bool = True, capture: Path | None = None,
            verdict_progress: Callable[[int, int], None] | None = None) -> Result:
    """Run the two-node loop; returns the assembled Result (also written to ``out``, with run.rrd
    unless ``record`` is false).  ``capture``: each node writes its sides there (``cosim node --capture``),
    then the senders' files get the fates the receivers' show (``channel.capture.annotate_sent``).
    ``verdict_progress(done, total)``: over the verdict's open-loop periods."""
    from channel.udp_forwarder import PortInUseError, UdpForwarder
    from .transport import bind_udp
    from ..network.channel import NetworkChannel
    from ..record.files import write_run
    out.mkdir(parents=True, exist_ok=True)
    for name in ("plant.jsonl", "controller.jsonl"):
        (out / name).unlink(missing_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.values, indent=1))
    section = {k: v for k, v in cfg.section("channel").items() if k != "enabled"}
    link_cfg = NetworkChannel.from_config(section, cfg.n_coeffs, cfg["basis.kind"], cfg["sim.period"],
                                          cfg["sim.seed"]).link.cfg
    scale = hs["time_scale"]
    key = signing_key(cfg, bool(hs.get("insecure")))
    socks, procs, fwds = [], [], []
    interrupted = frozen = False
    t_start = time.perf_counter()
    info: dict[str, Any] = {}
    try:
        try:
            plant_sock = bind_udp((HOST, hs["plant_port"]), "hil.plant_port")
            socks.append(plant_sock)
            ctrl_sock = bind_udp((HOST, hs["controller_port"]), "hil.controller_port")
            socks.append(ctrl_sock)
            fwd = UdpForwarder((HOST, hs["link_port"]), plant_sock.getsockname(), link_cfg, time_scale=scale,
                               accept_from=ctrl_sock.getsockname())
            fwds.append(fwd)
            state_to, state_from = ctrl_sock.getsockname(), plant_sock.getsockname()
            if hs["state_link"] == "forwarder":
                from channel.link import LinkConfig
                sfwd = UdpForwarder((HOST, 0), state_to, LinkConfig(seed=cfg["sim.seed"] + 1), time_scale=scale,
                                    accept_from=plant_sock.getsockname())
                fwds.append(sfwd)
                state_to, state_from = sfwd.address, sfwd.source_address
        except PortInUseError as e:
            raise HilError(e.strerror) from None
        info.update(plant=f"{HOST}:{plant_sock.getsockname()[1]}", controller=f"{HOST}:{ctrl_sock.getsockname()[1]}",
                    link=f"{HOST}:{fwd.address[1]}")
        common = node_arguments(out / "config.json", hs) + (["--capture", str(capture)] if capture else [])
        ctrl = start_node("controller", ctrl_sock, common, ["--control-to", f"{HOST}:{fwd.address[1]}",
                                                            "--peer", f"{state_from[0]}:{state_from[1]}",
                                                            "--records", str(out / "controller.jsonl")], key, stderr)
        procs.append(ctrl)
        plant = start_node("plant", plant_sock, common, ["--state-to", f"{state_to[0]}:{state_to[1]}",
                                                         "--peer", f"{HOST}:{fwd.source_address[1]}",
                                                         "--records", str(out / "plant.jsonl")]
                           + (["--mirror", mirror] if mirror else []), key, stderr)
        procs.append(plant)
        info["signed"] = key is not None
        info["pids"] = {"controller": ctrl.pid, "plant": plant.pid}
        write_whole(out / "pids.json", json.dumps(info["pids"]))
        for s in socks:            # the children hold them now
            s.close()
        socks.clear()
        _wait_ready(ctrl, "controller", hs["startup_timeout_s"])
        _wait_ready(plant, "plant", hs["startup_timeout_s"])
        # the forwarders are threads of this process: a full collection of its heap (large when run_hil is
        # called from a long-lived program) would stop them for tens of ms, i.e. add latency to the link
        gc.collect()
        gc.freeze()
        frozen = True
        for f in fwds:
            f.start()
        release([ctrl, plant], time.monotonic() + 0.02)
        if not quiet:
            print(f"cosim hil: plant {info['plant']}, controller {info['controller']}, link {info['link']}, "
                  f"time scale {scale:g} ({cfg['sim.periods']} periods ≈ "
                  f"{cfg['sim.periods'] * cfg['sim.period'] / scale:.1f} s)", file=sys.stderr, flush=True)
        limit = cfg["sim.periods"] * cfg["sim.period"] / scale * 2 + 30
        try:
            plant.wait(limit)
        except subprocess.TimeoutExpired:
            info["timeout"] = f"the plant did not finish within {limit:.0f} s"
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stop_all(procs)
        for s in socks:
            s.close()
        for f in fwds:
            info.setdefault("forwarders", []).append(_fwd_stats(f))
            try:
                f.close()
            except TimeoutError:
                pass
        if len(procs) == 2:
            info["exit_codes"] = {"controller": procs[0].returncode, "plant": procs[1].returncode}
        if frozen:
            gc.unfreeze()
    if capture is not None:
        from channel.capture import annotate_sent
        info["capture"] = {"directory": str(capture)}
        for direction in ("control", "state"):
            try:
                info["capture"][direction] = annotate_sent(capture, direction)
            except FileNotFoundError as err:       # a node that never started wrote nothing
                info["capture"][direction] = {"error": f"{err.filename} missing"}
    result = assemble(cfg, out, scale, hs, info, interrupted, verdict_progress)
    result.wall_s = time.perf_counter() - t_start
    write_run(result, out)
    if record:
        write_recording(result, out / "run.rrd")
    return result


def write_recording(result: Result, path: Path) -> None:
    """The same kind of rerun recording as ``cosim run``, replayed from the nodes' period records."""
    from ..record.recorder import Recorder
    with Recorder(path, result.config) as rec:
        for k in range(result.periods):
            rec.period(k, result)
        rec.finish(result)


def _fwd_stats(f) -> dict[str, Any]:
    s = f.stats
    return {"received": s.received, "forwarded": s.forwarded, "send_errors": s.send_errors,
            "max_late_s": s.max_late_s, "foreign": s.foreign, "dropped_full": s.dropped_full,
            "max_held_bytes_seen": s.max_held_bytes_seen, "link": {**asdict(s.link), "lost": s.link.lost}}


# ---------------------------------------------------------------------------------------- the combined result
class HilResult(Result):
    def summary(self) -> dict[str, Any]:
        s = super().summary()
        us = np.array(self.controller_us, dtype=float)
        s["controller_median_us"] = float(np.nanmedian(us)) if np.any(np.isfinite(us)) else None
        return s


def _stats(values: list[float | None]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return {"median": None, "p99": None, "max": None, "min": None, "n": 0}
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max()),
            "min": float(v.min()), "n": int(v.size)}


def assemble(cfg: Config, out: Path, time_scale: float, hs: dict[str, Any], info: dict[str, Any] | None = None,
             interrupted: bool = False, verdict_progress: Callable[[int, int], None] | None = None) -> Result:
    """One Result from ``out/plant.jsonl`` and ``out/controller.jsonl`` (whatever they hold);
    ``verdict_progress`` over the verdict's open loop."""
    from .accounts import frame_accounts, integrity_problems, node_problems
    from .transport import read_records, unvec
    info = info or {}
    plant_recs = read_records(out / "plant.jsonl")
    ctrl_recs = read_records(out / "controller.jsonl")
    periods = [r for r in plant_recs if "k" in r and "event" not in r]
    ctrl = {r["k"]: r for r in ctrl_recs if "k" in r and "event" not in r}
    events = [r for r in plant_recs + ctrl_recs if "event" in r]
    end = next((r for r in plant_recs if r.get("event") == "end"), None)
    res = HilResult(config=cfg)
    n = cfg.n_coeffs
    dtype = complex if cfg["basis.kind"] == "complex" else float
    cols: dict[str, list] = {c: [] for c in ("status", "dropout", "controller_seen", "latency_ms", "slack_ms",
                                             "compute_us", "state_wire_ms", "control_wire_ms", "lag_ms",
                                             "payload_bits", "frame_bytes")}
    lat, slack, compute, swire, cwire, lag = [], [], [], [], [], []
    for p in periods:
        k = p["k"]
        c = ctrl.get(k)
        theta = unvec(c["theta"]) if c else np.zeros(n, dtype=dtype)
        res.theta.append(theta)
        res.theta_hat.append(unvec(p["theta_hat"]))
        res.x.append(unvec(p["x"]))
        res.error_sq.append(p["error_sq"])
        res.traces.append(PeriodTrace(y=np.array(p["y"]), u=np.array(p["u"]), u_left=np.array(p["u_left"])))
        if "plan_entry" in p:                          # plans or event triggering: what played (cosim.loop)
            res.plan_source.append(None if p["plan_first"] is None else (p["plan_first"], p["plan_entry"]))
        if c is not None and "trigger" in c:
            res.triggered.append((c.get("status") != "not_sent", c["trigger"], c.get("trigger_delta")))
        res.nonzeros.append(c["nonzeros"] if c else 0)
        res.groups.append(c["groups"] if c else 0)
        res.controller_us.append(c["controller_us"] if c else math.nan)
        comp = (c["t_tx"] - c["t_rx"]) if c else None
        sw = (c["t_rx"] - p["t_send"]) if c else None
        res.timing.append(Timing(math.nan if sw is None else sw * time_scale,
                                 math.nan if c is None else (c["t_tx"] - p["t_send"]) * time_scale,
                                 p.get("arrival_s"), p.get("actuation_delay_s")))
        cw = (p["t_done"] - c["t_tx"]) if (c and p["t_done"] is not None) else None
        for lst, v in ((lat, p["latency_s"]), (slack, p["slack_s"]), (compute, comp), (swire, sw), (cwire, cw),
                       (lag, p["lag_s"])):
            lst.append(v)
        ms = lambda v: None if v is None else v * 1e3  # noqa: E731
        cols["status"].append(p["status"])
        cols["dropout"].append(int(p["dropout"]))
        cols["controller_seen"].append(int(c is not None))
        cols["latency_ms"].append(ms(p["latency_s"]))
        cols["slack_ms"].append(ms(p["slack_s"]))
        cols["compute_us"].append(None if comp is None else comp * 1e6)
        cols["state_wire_ms"].append(ms(sw))
        cols["control_wire_ms"].append(ms(cw))
        cols["lag_ms"].append(ms(p["lag_s"]))
        idle = c is not None and c.get("status") == "not_sent"        # held on purpose: nothing on the wire
        cols["payload_bits"].append(0 if idle else (c.get("payload_bits") if c else None))
        cols["frame_bytes"].append(0 if idle else (c.get("frame_bytes") if c else None))
    if end is not None:
        res.verdict, res.message = end["verdict"], end["message"]
        res.x_final = unvec(end["x_final"])
    else:
        res.verdict = "interrupted" if interrupted else "failed"
        res.message = "the plant node ended without its end record" + (" (Ctrl-C)" if interrupted else "")
        res.x_final = unvec(periods[-1]["x_next"]) if periods else None
    if interrupted and res.verdict == "ok":
        res.verdict = "interrupted"
    if info.get("timeout"):
        res.verdict, res.message = "failed", info["timeout"]
    period_wall = cfg["sim.period"] / time_scale
    held = {k for k, c in ctrl.items() if c.get("status") == "not_sent"}     # not sent on purpose: no miss
    misses = sum(p["status"] != "applied" and p["k"] not in held for p in periods)
    start = next((r for r in plant_recs if r.get("event") == "start"), {})
    sent = sum(c.get("n_frames", 0) for c in ctrl.values())
    rx = (end or {}).get("rx", {})
    frames = frame_accounts(sent, rx, info.get("forwarders"))
    problems = node_problems(end, ctrl_recs, info.get("exit_codes", {}))
    problems += integrity_problems(cfg, periods, ctrl)
    if frames.get("balanced") is False:
        problems.append(("degraded", f"the control frames do not balance: {frames['unaccounted']} of {sent} sent "
                                     "are neither delivered, late, corrupted on the link, lost on the link nor in "
                                     "flight (dropped by a socket buffer?)"))
    notes = []
    if frames.get("forged"):
        notes.append(f"{frames['forged']} datagrams that reached the plant from the peer's address failed "
                     "authentication or checks (" + ", ".join(f"{r} {n}" for r, n in frames["rejected_by"].items())
                     + "): forged, not the controller's frames; nothing of them was applied")
    stall = [(p["k"], p["lag_s"]) for p in periods if p.get("lag_s") is not None and p["lag_s"] > period_wall]
    if stall:      # named, not a verdict of its own: the periods it cost are already deadline misses
        k, worst_lag = max(stall, key=lambda kv: kv[1])
        notes.append(f"the plant node stalled: {len(stall)} periods began more than a period ({period_wall:.3g} s "
                     f"of wall time) late, the worst k={k} by {worst_lag:.3g} s")
    if problems and res.verdict in ("ok", "interrupted"):
        worst = "failed" if any(level == "failed" for level, _ in problems) else "degraded"
        if res.verdict == "ok" or worst == "failed":
            res.verdict, res.message = worst, "; ".join(msg for _, msg in problems)
    if res.verdict == "ok" and res.periods:
        judge_run(res, verdict_progress)    # does the loop control: the open loop on the same plant path, the trend
    if notes:               # named with the verdict, whatever it is
        res.message = "; ".join(m for m in (res.message, *notes) if m)
    hil = {
        "time_scale": time_scale, "period_wall_s": cfg["sim.period"] / time_scale,
        "deadline_wall_s": start.get("budget_s"), "allowance_s": hs["deadline_s"],
        "channel_deadline_s": cfg["channel.deadline_s"], "dropout_policy": cfg["channel.dropout"],
        "periods": len(periods), "deadline_misses": misses, "dropout_periods": misses,
        "latency_s": _stats(lat), "slack_s": _stats(slack), "compute_s": _stats(compute),
        "state_wire_s": _stats(swire), "control_wire_s": _stats(cwire), "start_lag_s": _stats(lag),
        "controller_periods": len(ctrl), "controller_starts": sum(r.get("event") == "start" and r.get("node") ==
                                                                  "controller" for r in ctrl_recs),
        "signed": info.get("signed", start.get("signed")), "frames": frames,
        "problems": [msg for _, msg in problems], "notes": notes,
        "controller_rx": next((r.get("rx") for r in reversed(ctrl_recs) if r.get("event") == "end"), None),
        "events": [{k: v for k, v in e.items() if k != "theta"} for e in events if e["event"] not in ("start", "end")],
        **{k: v for k, v in info.items() if k != "timeout"},
    }
    res.extra["hil"] = hil
    res.extra["period_columns"] = cols
    f = lambda v: "n/a" if v is None else f"{v * 1e3:.3g} ms"  # noqa: E731
    res.extra["report_lines"] = [
        f"HIL                 time scale {time_scale:g}, deadline {f(hil['deadline_wall_s'])} wall after x[k] is "
        f"sent; {misses} deadline misses of {len(periods)} periods (dropout {cfg['channel.dropout']})",
        f"latency             round trip median {f(hil['latency_s']['median'])}, p99 {f(hil['latency_s']['p99'])}; "
        f"compute median {f(hil['compute_s']['median'])}; slack min {f(hil['slack_s']['min'])}",
        f"frames              controller sent {sent}; plant took {frames.get('delivered', 'n/a')}, late "
        f"{frames.get('late', 'n/a')}, rejected {frames.get('rejected', 'n/a')}, lost {frames.get('lost', 'n/a')}; "
        f"foreign datagrams {frames.get('foreign', 'n/a')}; {'signed' if hil['signed'] else 'UNSIGNED'}",
    ] + [f"problem             {msg.splitlines()[0]}" for _, msg in problems] + \
        [f"note                {msg}" for msg in notes]
    from ..loop import attach_plan_report, attach_trigger_report
    if res.triggered:                  # event triggering and plans: the same accounting as cosim.loop
        attach_trigger_report(res)
    if res.plan_source:
        attach_plan_report(res)
    return res
