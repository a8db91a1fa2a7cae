"""Virtual DSP: the simulated servo behind the real wire protocol, in its own real-time loop.

    python -m rtctl.hil.dsp --transport serial --port pty          # makes a pty, prints its path
    python -m rtctl.hil.dsp --transport serial --port /dev/ttyUSB0 --baud 921600
    python -m rtctl.hil.dsp --transport slcan --port pty           # an slcan adapter on a pty
    python -m rtctl.hil.dsp --transport can --interface socketcan --channel vcan0

The loop runs on absolute deadlines of time.monotonic at `--loop-rate-hz`: it
drains the link, applies the last valid command (zero-order hold), steps the
plant one period, and sends FEEDBACK every 1/feedback-rate and HEARTBEAT every
1/heartbeat-rate. Its watchdog: while ENABLED, no valid new command for
`--watchdog-ms` puts the valve at the safe current, latches FAULT_WATCHDOG and
enters SAFE_FAULT, which only a command with enable = 0 (then enable = 1) leaves.

Events (ready, state changes, exit) are printed as one `dsp: key=value ...` line each.

This module is the command line (the only part that reads an rtctl config); the simulated
servo (device logic, plant, encoder, disturbance) is rtctl.hil.plant.servo, the firmware and
its loop rtctl.hil.dsp.runner, the links rtctl.hil.dsp.links over the ports of
rtctl.hil.dsp.ports, the injected faults rtctl.hil.dsp.faults.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable

from rtctl.drivers.wire import protocol
from rtctl.drivers.base import DriverError
from rtctl.hil.plant.faults import FaultSpec, parse_fault
from rtctl.hil.dsp.faults import FaultyLink
from rtctl.hil.dsp.links import CanLink, SerialLink, SlcanLink
from rtctl.hil.dsp.ports import open_port
from rtctl.hil.dsp.runner import DspCore, DspSettings, Link, run
from rtctl.runtime import rt_os
from rtctl.config.daemon import RtSettings
from rtctl.core.params import DisturbanceParams
from rtctl.core.units import MM, MS


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m rtctl.hil.dsp", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="rtctl config (plant, encoder, limits, driver): a path or a shipped "
                    "name such as serial-dsp.yaml (rtctl list configs); default the shipped testbed.yaml")
    ap.add_argument("--transport", choices=("serial", "slcan", "can"), required=True)
    ap.add_argument("--port", help="serial/slcan: device path, pyserial URL, or 'pty' to make one")
    ap.add_argument("--baud", type=int, help="serial/slcan baud rate (default: config or 921600)")
    ap.add_argument("--interface", help="can: python-can interface (default: config or socketcan)")
    ap.add_argument("--channel", help="can: python-can channel (vcan0, can0, ...)")
    ap.add_argument("--bitrate", type=int, help="can: bit rate (default: config's)")
    ap.add_argument("--node-id", type=int, help="CAN node id (default: config's driver.node_id or 1)")
    ap.add_argument("--loop-rate-hz", type=float, default=1000.0, help="plant step rate")
    ap.add_argument("--feedback-rate-hz", type=float, help="default: the config's loop.rate_hz")
    ap.add_argument("--heartbeat-rate-hz", type=float, default=10.0)
    ap.add_argument("--watchdog-ms", type=float, default=100.0)
    ap.add_argument("--x0-mm", type=float, default=0.0, help="initial piston position")
    ap.add_argument("--force-n", type=float, default=0.0, help="constant disturbance force")
    ap.add_argument("--duration-s", type=float, help="stop after this long (default: run until signalled)")
    ap.add_argument("--inject", metavar="FAULT@SECONDS[:DURATION]", action="append", default=[],
                    type=_fault_arg, help="inject a fault, SECONDS after the host first enables the "
                    "valve (repeatable; see FaultyLink)")
    ap.add_argument("--fault-seed", type=int, default=0, help="seed of the injected bit errors")
    ap.add_argument("--sched-fifo", type=_priority, default=0, metavar="PRIO",
                    help="run SCHED_FIFO at priority 1-99, as the real DSP's firmware runs unpreempted "
                         "(needs CAP_SYS_NICE; refused: a warning and on without it; default 0: off)")
    return ap


def _priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"a priority 0-99, got {text!r}")
    return value


def _fault_arg(text: str) -> FaultSpec:
    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def make_core(send: Callable[[int, bytes], None], settings: DspSettings | None = None,
              config_path: str | None = None, **kw: object) -> DspCore:
    """A DspCore with the plant and encoder of an rtctl config (default: testbed.yaml)."""
    from rtctl.config import default_config_path, load_config

    cfg = load_config(config_path or default_config_path())
    s = settings or DspSettings(feedback_rate_hz=min(cfg.loop.rate_hz, 1000.0),
                                safe_current_a=cfg.limits.safe_current_a)
    return DspCore(cfg.plant, cfg.encoder, s, send, **kw)  # type: ignore[arg-type]


def _setup(args: argparse.Namespace) -> tuple[DspCore, Link]:
    from rtctl.config import default_config_path, load_config

    cfg = load_config(args.config or default_config_path())
    opts = dict(cfg.driver.options)
    node_id = args.node_id if args.node_id is not None else int(opts.get("node_id", 1))
    settings = DspSettings(
        node_id=node_id, loop_rate_hz=args.loop_rate_hz,
        feedback_rate_hz=args.feedback_rate_hz or min(cfg.loop.rate_hz, args.loop_rate_hz),
        heartbeat_rate_hz=args.heartbeat_rate_hz, watchdog_s=args.watchdog_ms * MS,
        safe_current_a=cfg.limits.safe_current_a, x0_m=args.x0_mm * MM)
    if args.transport == "can":
        channel = args.channel or opts.get("channel")
        if not channel:
            raise ValueError("--channel is required for --transport can")
        link: Link = CanLink(args.interface or str(opts.get("interface", "socketcan")), str(channel),
                             args.bitrate or opts.get("bitrate"), node_id)
    else:
        if not args.port:
            raise ValueError(f"--port is required for --transport {args.transport}")
        port, path = open_port(args.port, args.baud or int(opts.get("baud", 921600)))
        link = SerialLink(port, path) if args.transport == "serial" else SlcanLink(port, path, node_id)
    core = DspCore(cfg.plant, cfg.encoder, settings, link.send,
                   disturbance=DisturbanceParams(constant_n=args.force_n), on_event=_print_event)
    if args.inject:
        try:
            link = FaultyLink(link, core, args.inject, args.fault_seed)
        except ValueError:
            link.close()
            raise
    return core, link


def _print_event(line: str) -> None:
    print(f"dsp: {line}", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        core, link = _setup(args)
    except Exception as exc:  # config, port or bus errors: one line, no traceback
        text = str(exc).strip().splitlines()
        print(f"dsp: error: {text[0] if text else type(exc).__name__}", file=sys.stderr)
        return 2
    if args.sched_fifo:   # before `run` starts its threads: they inherit the policy
        logging.basicConfig(stream=sys.stderr, format="dsp: warning: %(message)s")
        rt_os.apply(RtSettings(sched_fifo_priority=args.sched_fifo, gc_freeze=False))  # warns if refused
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    s = core.settings
    _print_event(f"event=ready transport={link.kind} port={link.path} node={s.node_id} "
                 f"loop_hz={s.loop_rate_hz:g} feedback_hz={core.param(protocol.PARAM_FEEDBACK_RATE_HZ):g} "
                 f"heartbeat_hz={core.param(protocol.PARAM_HEARTBEAT_RATE_HZ):g} "
                 f"watchdog_s={s.watchdog_s:g}")
    code = 0
    try:
        run(core, link, stop, args.duration_s)
    except (OSError, DriverError, ValueError) as exc:
        text = str(exc).strip().splitlines()
        print(f"dsp: error: {text[0] if text else type(exc).__name__}", file=sys.stderr)
        code = 1
    finally:
        link.close()
    device = core.device
    _print_event(f"event=exit rx_ok={device.rx_ok} rx_errors={device.rx_errors} "
                 f"watchdog_trips={device.watchdog_trips} overruns={core.overruns} plant_periods={core.plant_steps}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
