"""`rtctl conformance`: check a device (a board, the virtual DSP, the C reference) against
the wire protocol and print a pass/fail table, one row per rule."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, whole_number
from rtctl.conformance.link import CanTester, SerialTester


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.conformance import RULES
    from rtctl.drivers.wire.protocol import DEFAULT_NODE_ID, MAX_NODE_ID

    p = sub.add_parser("conformance", help="check a DSP board against the wire protocol: a pass/fail table",
                       description="Talk to a device over a serial port or a CAN bus and check each rule of "
                                   "docs/protocol.md: version, parameters, framing, CRC and malformed-frame "
                                   "rejection, sequence handling, watchdog timing, the fault latch, fault "
                                   "bits, heartbeat and lock, the safe action. It enables the valve with "
                                   "small currents: hydraulics at low pressure, the E-stop at hand "
                                   "(docs/commissioning.md). Exit 0 when every rule passes, 4 when one "
                                   "fails, 3 when the device cannot be reached or a rule could not be "
                                   "judged (the host stalled).")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", metavar="PATH", help="serial port, pty or pyserial URL of the device")
    where.add_argument("--can", metavar="INTERFACE:CHANNEL",
                       help="python-can bus, e.g. socketcan:can0 or udp_multicast:239.74.163.2")
    p.add_argument("--baud", type=whole_number(1), default=921600, help="serial line rate")
    p.add_argument("--bitrate", type=whole_number(1), help="CAN bit rate, for backends that set it")
    p.add_argument("--node-id", type=whole_number(0, MAX_NODE_ID), default=DEFAULT_NODE_ID, metavar="N",
                   help="the device's CAN node")
    add_config_arg(p)
    p.add_argument("--sched-fifo", type=whole_number(0, 99), default=0, metavar="PRIO",
                   help="run the tester SCHED_FIFO at 1-99, as the daemon runs: a host preempted for half "
                        "the watchdog time makes a rule inconclusive (default 0: off)")
    p.add_argument("--rule", action="append", choices=tuple(RULES), help="check only this rule (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=main)


def _open(args: argparse.Namespace) -> CanTester | SerialTester:
    from rtctl.core.schema import ConfigError

    if args.port:
        return SerialTester(args.port, args.baud)
    interface, sep, channel = args.can.partition(":")
    if not sep or not interface or not channel:
        raise ConfigError(f"--can {args.can!r}: give INTERFACE:CHANNEL, e.g. socketcan:can0")
    return CanTester(interface, channel, args.node_id, args.bitrate)


def main(args: argparse.Namespace) -> int:
    from rtctl.commands.common import load
    from rtctl.conformance import RULES, rig_of, run_conformance
    from rtctl.core.exit_codes import EXIT_FAULT, EXIT_LINK
    from rtctl.core.text import dump_json

    config = load(args)             # before the link: a bad config costs no session
    rig = rig_of(config)
    link = _open(args)
    if args.sched_fifo:
        from rtctl.config.daemon import RtSettings
        from rtctl.runtime import rt_os
        rt_os.apply(RtSettings(sched_fifo_priority=args.sched_fifo, gc_freeze=False), label="conformance")
    try:
        results = run_conformance(link, rig, args.rule or tuple(RULES))
    finally:
        link.close()
    if args.json:
        print(dump_json({"device": link.name, "rules": [{"rule": r.rule, "status": r.status, "detail": r.detail}
                                                         for r in results]}))
    else:
        print(table(link.name, results))
    if any(r.status == "fail" for r in results):
        return EXIT_FAULT
    return EXIT_LINK if any(r.status == "inconclusive" for r in results) else 0


def table(device: str, results) -> str:
    """The verdicts as an aligned table, with a count line."""
    width = max(len(r.rule) for r in results)
    lines = [f"conformance of {device} to docs/protocol.md", f"{'rule':<{width}}  result        detail"]
    lines += [f"{r.rule:<{width}}  {r.status.upper():<12}  {r.detail}" for r in results]
    failed = [r.rule for r in results if r.status == "fail"]
    lines.append(f"{sum(r.status == 'pass' for r in results)} passed, {len(failed)} failed"
                 + (f" ({', '.join(failed)})" if failed else ""))
    return "\n".join(lines)
