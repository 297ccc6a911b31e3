"""``cosim node plant|controller``: one node of the two-process loop (``cosim.hil.nodes``).

    cosim node plant      [CONFIG] [--set ...] --listen 127.0.0.1:P --state-to 127.0.0.1:C [--time-scale S]
    cosim node controller [CONFIG] [--set ...] --listen 127.0.0.1:C --control-to 127.0.0.1:F [--time-scale S]

``cosim hil`` starts both with ``--listen-fd`` (a socket it bound), ``--config-json`` (the resolved
configuration), ``--signing-key-fd`` (a pipe holding the run's fresh key) and ``--peer`` (the address the
peer's datagrams come from); a user can start them by hand on chosen ports. A node signs and verifies
every frame: it needs the shared key (``--set channel.signing_key_file=FILE``, the same file for both
nodes), or ``--insecure`` to run unsigned, where anyone who can reach its port can steer it.
"""
from __future__ import annotations

import argparse
import select
import socket
import sys

from ..config import ConfigError
from .args import add_config_args, config_from_args


def register(subparsers) -> None:
    """``cosim node plant`` and ``cosim node controller``."""
    node = subparsers.add_parser("node", help="run one node of the two-process loop (plant or controller)")
    roles = node.add_subparsers(dest="role", required=True)
    for role, help_ in (("plant", "plant, DAC, sensor and decoder; the clock master"),
                        ("controller", "controller and encoder; answers each state with θ[k]")):
        p = roles.add_parser(role, help=help_)
        _add_common(p)
        p.add_argument("--listen", metavar="HOST:PORT", help="UDP address to receive on (e.g. 127.0.0.1:14551)")
        p.add_argument("--listen-fd", type=int, default=None, help=argparse.SUPPRESS)
        p.add_argument("--exit-with-parent", action="store_true", help="stop when the parent process exits")
        p.add_argument("--peer", metavar="HOST:PORT", help="accept datagrams only from this UDP address (the "
                       + ("link forwarder or the controller" if role == "plant" else "plant or the state forwarder")
                       + "); others are counted as foreign")
        p.add_argument("--allow-remote", action="store_true", help="accept a --listen address that is not loopback "
                       "(the node is then reachable from the network; signed only: refused with --insecure)")
        p.add_argument("--insecure", action="store_true", help="run unsigned (no channel.signing_key_file): "
                       "anyone who can reach the port can steer the node")
        p.add_argument("--signing-key-fd", type=int, default=None, help=argparse.SUPPRESS)
        p.add_argument("--wait-go", action="store_true", help="start on a line 'go [T0]' on stdin (T0: the "
                       "plant's clock origin, CLOCK_MONOTONIC seconds)")
        if role == "plant":
            p.add_argument("--state-to", required=True, metavar="HOST:PORT", help="where PLANT_STATE frames go")
            p.add_argument("--mirror", metavar="HOST:PORT", help="copy every datagram sent, and every one received "
                                                                 "from the peer's address, here (e.g. a "
                                                                 "pymavlink.mavutil listener)")
        else:
            p.add_argument("--control-to", required=True, metavar="HOST:PORT",
                           help="where SPARSE_CONTROL frames go (the link forwarder, or the plant)")
        p.set_defaults(func=cmd_node)


def _add_common(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument("--config-json", metavar="FILE", help="flat JSON of resolved config values (used by cosim hil)")
    p.add_argument("--time-scale", type=float, default=None, help="hil.time_scale: simulated s per wall s")
    p.add_argument("--deadline", type=float, default=None, help="hil.deadline_s: wall-clock allowance, s")
    p.add_argument("--records", metavar="FILE", help="append one JSON line per period to FILE (flushed)")
    p.add_argument("--capture", metavar="DIR", help="write this node's datagrams, as sent and as received, to "
                   "DIR/<direction>_<side>.{tlog,pcapng} (wall-clock time; the plant: state_sent and "
                   "control_received, the controller: control_sent and state_received)")


def _node_socket(args, what: str) -> socket.socket:
    from ..hil.transport import bind_udp, parse_address
    if args.listen_fd is not None:
        return socket.socket(fileno=args.listen_fd)
    if not args.listen:
        raise ValueError(f"{what}: give --listen HOST:PORT")
    host, port = parse_address(args.listen)
    if args.allow_remote and args.insecure:
        raise ValueError(f"{what}: --allow-remote with --insecure would let anyone on the network steer the node; "
                         "sign the frames (channel.signing_key_file) to listen beyond loopback")
    if not args.allow_remote:
        from channel.address import loopback
        loopback(host, "--listen", f"{what} (without --allow-remote)")
    return bind_udp((host, port), what)


#: how long a node waits for its key on --signing-key-fd before giving up
KEY_FD_TIMEOUT_S = 10.0


def _signing_key(args, cfg, stop=None) -> bytes | None:
    """The node's key: an inherited pipe (cosim hil), else the configured key or passphrase file; None only
    with --insecure, which contradicts either.  The pipe is read bounded and non-blocking, in steps that see a
    stop request (SIGTERM, SIGINT) at once: a writer that never writes or never closes cannot hold the node."""
    from ..network.settings import signing_secret
    configured = cfg["channel.signing_key_file"] or cfg["channel.signing_passphrase_file"]
    if args.insecure and (args.signing_key_fd is not None or configured):
        raise ValueError("--insecure contradicts " + ("--signing-key-fd" if args.signing_key_fd is not None else
                                                      "channel.signing_key_file / signing_passphrase_file")
                         + ": give one of them")
    if args.signing_key_fd is not None:
        return _read_key_fd(args.signing_key_fd, stop)
    if configured:
        return signing_secret(cfg.values, "channel.")
    if not args.insecure:
        raise ValueError("signing is required on the wire: give --set channel.signing_key_file=FILE (a 32-byte key, "
                         "the same file for both nodes; e.g. head -c 32 /dev/urandom > key && chmod 600 key), or "
                         "--insecure to run unsigned")
    return None


def _read_key_fd(fd: int, stop=None) -> bytes:
    """32 bytes from ``fd`` (a pipe the parent wrote and closed); not stdin, stdout or stderr."""
    import os
    import time
    if fd < 3:
        raise ValueError(f"--signing-key-fd {fd}: 0, 1 and 2 are stdin, stdout and stderr, never a key pipe")
    try:
        os.set_blocking(fd, False)
    except OSError as err:
        raise ValueError(f"--signing-key-fd {fd}: not an open file descriptor ({err.strerror})") from None
    key, until = b"", time.monotonic() + KEY_FD_TIMEOUT_S
    try:
        while len(key) <= 32:
            if stop:
                raise ValueError(f"--signing-key-fd {fd}: stopped while waiting for the key")
            left = until - time.monotonic()
            if left <= 0:
                raise ValueError(f"--signing-key-fd {fd}: no complete key within {KEY_FD_TIMEOUT_S:g} s (the writer "
                                 f"sent {len(key)} bytes and did not close the pipe)")
            if not select.select([fd], [], [], min(0.05, left))[0]:
                continue
            try:
                chunk = os.read(fd, 33 - len(key))
            except BlockingIOError:
                continue
            if not chunk:                              # the writer closed: that is the whole key
                break
            key += chunk
    finally:
        os.close(fd)
    if len(key) != 32:
        raise ValueError(f"--signing-key-fd {fd}: read {len(key)}{'+' if len(key) > 32 else ''} bytes, expected a "
                         "32-byte key")
    if not any(key):
        raise ValueError(f"--signing-key-fd {fd}: an all-zero key")
    return key


def _wait_go(stop) -> float | None:
    """Block until 'go [T0]' on stdin (or a stop); returns T0 if given."""
    while not stop and not select.select([sys.stdin], [], [], 0.05)[0]:
        pass
    if stop:
        return None
    words = sys.stdin.readline().split()
    if len(words) > 1:
        return float(words[1])
    return None


def cmd_node(args) -> int:
    from channel.udp_forwarder import PortInUseError
    from ..hil.nodes import ControllerNode, PlantNode
    from ..hil.orchestrator import hil_settings
    from ..hil.transport import Records, StopFlag, parse_address
    stop = StopFlag(watch_parent=args.exit_with_parent).install()
    try:
        cfg = config_from_args(args)
        hs = hil_settings(cfg, {"hil.time_scale": args.time_scale,
                                "hil.deadline_s": args.deadline})
        key = _signing_key(args, cfg, stop)
        peer = parse_address(args.peer) if args.peer else None
        sock = _node_socket(args, f"cosim node {args.role}")
        records = Records(args.records)
        if args.role == "plant":
            node = PlantNode(cfg, sock, parse_address(args.state_to), hs["time_scale"], hs["deadline_s"], records,
                             stop, hs["peer_lost_periods"], parse_address(args.mirror) if args.mirror else None,
                             signing_key=key, control_from=peer)
        else:
            node = ControllerNode(cfg, sock, parse_address(args.control_to), hs["time_scale"], records, stop,
                                  hs["peer_lost_periods"], signing_key=key, state_from=peer,
                                  allowance_s=hs["deadline_s"])
    except PortInUseError as e:
        print(f"cosim: {e.strerror}", file=sys.stderr)
        return 2
    except (ConfigError, ValueError, OSError) as e:
        print(f"cosim node {args.role}: error: {e}", file=sys.stderr)
        return 2
    host, port = sock.getsockname()
    if args.capture:
        from channel.capture import LinkCapture
        own = (host, port)
        if args.role == "plant":
            node.capture = LinkCapture(args.capture, controller=node.state_to, plant=own, clock="wall",
                                       files=(("state", "sent"), ("control", "received")), hold_sent=False)
        else:
            node.capture = LinkCapture(args.capture, controller=own, plant=node.control_to, clock="wall",
                                       files=(("control", "sent"), ("state", "received")), hold_sent=False)
    print(f"READY {args.role} {host}:{port}", flush=True)
    try:
        if args.wait_go:
            node.t0 = _wait_go(stop)
        verdict = node.run()
    finally:
        records.close()
        sock.close()
        if node.capture is not None:
            node.capture.close()        # what was captured stays, whatever ended the run
    print(f"cosim node {args.role}: {verdict}", file=sys.stderr, flush=True)
    return {"ok": 0, "interrupted": 130}.get(verdict, 1)
