"""`rtctl ctl`: talk to a running `rtctl run` over its control socket (one JSON reply on stdout;
`status` as a table on a terminal, `watch` live)."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.commands.common import add_config_arg, bounded_float, whole_number
    from rtctl.commands.ctl_view import WATCH_INTERVAL_S
    from rtctl.controllers import CONTROLLER_NAMES

    p = sub.add_parser("ctl", help="control a running daemon: status, switch, reference, stop, reset",
                       description="Send one request to `rtctl run` and print its JSON reply (`status` "
                                   "on a terminal: a table; --json for the JSON), or `watch` the daemon "
                                   "live. Exit 0 when the daemon accepted it, 2 when it refused, 3 when "
                                   "unreachable.")
    add_config_arg(p)
    p.add_argument("--socket", metavar="PATH", help="control socket (default: the config's daemon.socket_path)")
    p.add_argument("--timeout-s", type=bounded_float(0.0, 3600.0), default=5.0, metavar="S",
                   help="seconds to wait for the reply (default: 5)")
    cmds = p.add_subparsers(dest="ctl_command", required=True, metavar="REQUEST")
    st = cmds.add_parser("status", help="controller, state, cycles, overruns, latency, position, current, faults "
                         "(a table on a terminal)")
    st.add_argument("--json", action="store_true", help="the JSON reply even on a terminal")
    w = cmds.add_parser("watch", help="status live: position, reference, current, faults, the active controller")
    w.add_argument("--interval-s", type=bounded_float(0.01, 60.0), default=WATCH_INTERVAL_S, metavar="S",
                   help="seconds between samples")
    w.add_argument("--count", type=whole_number(1), metavar="N", help="stop after N samples (default: Ctrl-C)")
    sw = cmds.add_parser("switch", help="switch the controller (bumpless)")
    sw.add_argument("controller", choices=CONTROLLER_NAMES)
    ref = cmds.add_parser("reference", help="go to a set-point (mm) or start a scenario")
    ref.add_argument("position_mm", nargs="?", type=float, help="set-point in mm")
    ref.add_argument("--scenario", help="scenario name in configs/scenarios/ or a YAML path")
    cmds.add_parser("stop", help="valve to the safe current and stop the daemon")
    cmds.add_parser("reset", help="clear a latched fault and re-arm, holding the current position")
    p.set_defaults(func=main)


def request_of(args: argparse.Namespace) -> dict:
    """The JSON request an invocation sends."""
    cmd = args.ctl_command
    if cmd == "switch":
        return {"cmd": "switch", "controller": args.controller}
    if cmd == "reference":
        if (args.position_mm is None) == (args.scenario is None):
            from rtctl.daemon.control_socket import RequestError
            raise RequestError("reference: give a set-point in mm or --scenario NAME (not both)")
        if args.scenario is not None:
            return {"cmd": "reference", "scenario": args.scenario}
        return {"cmd": "reference", "position_mm": args.position_mm}
    return {"cmd": "status" if cmd == "watch" else cmd}


def socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        return args.socket
    from rtctl.commands.common import load

    return load(args).daemon.socket_path


def main(args: argparse.Namespace) -> int:
    from rtctl.core.exit_codes import EXIT_CONFIG, EXIT_LINK
    from rtctl.commands.common import error
    from rtctl.core.text import dump_json
    from rtctl.daemon.control_socket import ControlSocketError, RequestError, request

    try:
        req = request_of(args)
    except RequestError as exc:
        error(str(exc))
        return EXIT_CONFIG
    path = socket_path(args)
    try:
        if args.ctl_command == "watch":
            from rtctl.commands.ctl_view import watch
            try:
                watch(lambda: request(path, {"cmd": "status"}, timeout_s=args.timeout_s), args.interval_s,
                      args.count)
            except KeyboardInterrupt:   # how a watch ends
                pass
            return 0
        reply = request(path, req, timeout_s=args.timeout_s)
    except ControlSocketError as exc:
        error(str(exc))
        return EXIT_LINK
    if args.ctl_command == "status" and reply.get("ok", True) and not args.json and sys.stdout.isatty():
        from rtctl.commands.ctl_view import status_table
        print(status_table(reply))
        return 0
    print(dump_json(reply))
    if not reply.get("ok", False):
        error(str(reply.get("error", "request refused")))
        return EXIT_CONFIG
    return 0
