"""What a HIL run's records say about its frames and nodes, for ``cosim.hil.orchestrator.assemble``: the
control frames' balance (only what the plant can attribute to the controller), how each node ended, and
whether the controller acted on the plant's states and the plant applied the controller's commands."""
from __future__ import annotations

import signal
from typing import Any

import numpy as np

from ..config import Config


def frame_accounts(sent: int, rx: dict[str, Any], forwarders: list[dict] | None) -> dict[str, Any]:
    """The controller's frames by fate at the plant: ``sent = delivered + late + corrupted + lost``, where
    only what the plant could attribute to the controller counts — frames taken or late (a verified
    signature, or unsigned every check passed) and the ones the link itself corrupted (the forwarder counts
    them).  Every other rejection came from outside, whatever address it bore (a forger with a raw socket can
    use the peer's): it is ``forged`` with its reasons and never enters the balance, so it can neither make a
    clean run look unbalanced nor cancel a real loss.  ``lost`` is what is left (never clamped), checked
    against what the forwarder saw lost, in flight or dropped (``unaccounted`` ≠ 0: datagrams vanished outside
    the link, e.g. a full socket buffer)."""
    if not rx:
        return {"sent": sent}
    delivered = sum(rx.get(k, 0) for k in ("complete", "accepted", "ignored"))
    f = forwarders[0] if forwarders else None               # the control link
    corrupted = f["link"].get("corrupted", 0) if f else 0
    rejected = rx.get("rejected", 0)
    out: dict[str, Any] = {"sent": sent, "delivered": delivered, "late": rx.get("late", 0),
                           "corrupted": min(corrupted, rejected), "rejected": rejected,
                           "rejected_by": rx.get("rejected_by", {}), "forged": max(rejected - corrupted, 0),
                           "duplicate": rx.get("duplicate", 0), "foreign": rx.get("foreign", 0),
                           "foreign_by": dict(rx.get("foreign_by", {}))}
    out["lost"] = sent - delivered - out["late"] - out["corrupted"]
    if f:
        out["foreign"] += f.get("foreign", 0)
        if f.get("foreign"):
            out["foreign_by"]["at_forwarder"] = f["foreign"]
        out["lost_on_link"], out["in_flight"] = f["link"]["lost"], f["link"]["in_flight"]
        out["dropped_by_forwarder"] = f.get("dropped_full", 0)
        out["unaccounted"] = out["lost"] - out["lost_on_link"] - out["in_flight"] - out["dropped_by_forwarder"]
        out["balanced"] = out["unaccounted"] == 0
    return out


def node_problems(plant_end: dict | None, ctrl_recs: list[dict], exit_codes: dict[str, int | None]
                   ) -> list[tuple[str, str]]:
    """How each node ended: its end record (after its last start) and its exit code."""
    problems = []
    starts = [i for i, r in enumerate(ctrl_recs) if r.get("event") == "start"]
    ctrl_end = next((r for r in ctrl_recs[starts[-1]:] if r.get("event") == "end"), None) if starts else None
    if ctrl_end is None:
        problems.append(("failed", "the controller node " + ("never started" if not starts else
                         "ended without its end record") + f" (exit code {exit_codes.get('controller')})"))
    elif ctrl_end["verdict"] in ("failed", "degraded"):
        problems.append((ctrl_end["verdict"], f"controller node: {ctrl_end.get('message', '')}"))
    ended = {"controller": ctrl_end is not None, "plant": plant_end is not None}
    for role, code in exit_codes.items():
        # our own SIGTERM may reach a node that has written its end record and is exiting: not a failure
        if code is not None and code < 0 and not (code == -signal.SIGTERM and ended[role]):
            problems.append(("failed", f"the {role} node was killed by signal {signal.Signals(-code).name}"))
    if plant_end is not None and plant_end["verdict"] == "ok" and exit_codes.get("plant") not in (None, 0):
        problems.append(("failed", f"the plant node exited with code {exit_codes['plant']}"))
    return problems


def integrity_problems(cfg: Config, periods: list[dict], ctrl: dict[int, dict]) -> list[tuple[str, str]]:
    """Did the controller act on the states the plant sent, and did the plant apply the commands the
    controller sent? (An unsigned run can be steered by anyone who reaches a port; this says whether it was.)"""
    from channel.codec import decode, encode
    from ..network.settings import codec_config
    from .transport import unvec
    codec = codec_config(cfg.section("channel"))
    forged_states, forged_commands = [], []
    for p in periods:
        c = ctrl.get(p["k"])
        if c is not None and "x" in c and c["x"] != p["x"]:
            forged_states.append(p["k"])
        if p.get("plan_first") is not None:        # a plan's entry played: the plan its controller sent?
            src = ctrl.get(p["plan_first"])
            if src is not None and src.get("status") == "sent":
                rows = np.array([unvec(r) for r in src["plan"]]) if "plan" in src else unvec(src["theta"])
                sent = np.atleast_2d(decode(encode(rows, cfg["basis.kind"], codec)))[p["plan_entry"]]
                if not np.array_equal(sent, unvec(p["theta_hat"])):
                    forged_commands.append(p["k"])
        elif c is not None and p["status"] == "applied" and c.get("status") == "sent":
            sent = decode(encode(unvec(c["theta"]), cfg["basis.kind"], codec))
            if not np.array_equal(sent, unvec(p["theta_hat"])):
                forged_commands.append(p["k"])
    out = []
    if forged_states:
        out.append(("degraded", f"the controller acted on {len(forged_states)} states the plant did not send "
                                f"(k = {forged_states[:5]}{' …' if len(forged_states) > 5 else ''})"))
    if forged_commands:
        out.append(("degraded", f"the plant applied {len(forged_commands)} commands the controller did not send "
                                f"(k = {forged_commands[:5]}{' …' if len(forged_commands) > 5 else ''})"))
    return out
