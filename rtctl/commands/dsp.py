"""`rtctl dsp`: the virtual DSP, the simulated servo behind the real wire protocol (hil/dsp/cli.py)."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, add_seed_arg, bounded_float, positive_float, whole_number
from rtctl.commands.hil import fault_spec

TRANSPORTS = ("serial", "slcan", "can")


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.config import LOOP_RATE_HZ_RANGE
    from rtctl.drivers.wire.protocol import MAX_NODE_ID

    lo, hi = LOOP_RATE_HZ_RANGE
    p = sub.add_parser("dsp", help="run the virtual DSP: the simulated servo on a serial port, pty or CAN bus",
                       description="Play the servo's DSP board for `rtctl run`: simulate the plant of the "
                                   "config in real time and speak the wire protocol over a serial port "
                                   "(--port pty makes a pseudo-terminal), an slcan adapter or a CAN bus, "
                                   "with the board's watchdog (no valid command for --watchdog-ms: safe "
                                   "current, latched). Prints one `dsp: event=...` line when ready (with "
                                   "the port the host is to open), on each state change and at exit; runs "
                                   "until SIGTERM/SIGINT or --duration-s. Exit 2 when the options, config "
                                   "or port are wrong, 3 when the link fails while running.")
    add_config_arg(p)
    p.add_argument("--transport", choices=TRANSPORTS, required=True, help="the link the host talks over")
    p.add_argument("--port", metavar="PATH", help="serial/slcan: device path, pyserial URL, or 'pty' to make one")
    p.add_argument("--baud", type=whole_number(1), help="serial/slcan baud rate (default: the config's "
                   "driver.baud, else 921600)")
    p.add_argument("--interface", help="can: python-can interface (default: the config's driver.interface, "
                   "else socketcan)")
    p.add_argument("--channel", help="can: python-can channel (vcan0, can0, ...; default: the config's)")
    p.add_argument("--bitrate", type=whole_number(1), help="can: bit rate (default: the config's)")
    p.add_argument("--node-id", type=whole_number(0, MAX_NODE_ID), metavar="N",
                   help=f"CAN node id, 0..{MAX_NODE_ID} (default: the config's driver.node_id, else 1)")
    p.add_argument("--loop-rate-hz", type=bounded_float(lo, hi), default=1000.0, metavar="HZ",
                   help=f"the DSP's own loop: plant steps per second, {lo:g}..{hi:g}")
    p.add_argument("--feedback-rate-hz", type=bounded_float(0.0, hi), metavar="HZ",
                   help="FEEDBACK frames per second, at most the loop rate (default: the config's loop.rate_hz)")
    p.add_argument("--heartbeat-rate-hz", type=bounded_float(0.0, hi), default=10.0, metavar="HZ",
                   help="HEARTBEAT frames per second")
    p.add_argument("--watchdog-ms", type=bounded_float(0.0, 60_000.0), default=100.0, metavar="MS",
                   help="safe current after this long without a valid command")
    p.add_argument("--initial-position-mm", type=finite_float, metavar="MM",
                   help="where the simulated piston starts, within the stroke (default: mid-stroke)")
    p.add_argument("--safe-action", choices=("hold", "center", "zero-current"), metavar="ACTION",
                   help="what the DSP does outside ENABLED: hold, center or zero-current "
                        "(default: the config's limits.safe_action)")
    p.add_argument("--force-n", type=finite_float, default=0.0, metavar="N", help="constant disturbance force")
    p.add_argument("--duration-s", type=positive_float, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.add_argument("--inject", metavar="FAULT@SECONDS[:DURATION]", action="append", default=[],
                   type=fault_spec, help="inject a fault, SECONDS after the host first enables the valve "
                   "(repeatable; rtctl list faults; not the host-side overrun)")
    add_seed_arg(p, 0, "seed of the injected bit errors")
    w = p.add_argument_group("a rig wired wrong (what `rtctl commission` must find)")
    w.add_argument("--swap-valve-leads", action="store_true", help="positive current retracts the piston")
    w.add_argument("--reverse-encoder", action="store_true", help="the encoder counts down as the piston extends")
    w.add_argument("--encoder-zero-mm", type=finite_float, default=0.0, metavar="MM",
                   help="what the encoder reads at the retracted end stop")
    w.add_argument("--null-bias-ma", type=finite_float, metavar="MA",
                   help="the valve's null bias (default: the config's plant.valve_null_bias_ma)")
    p.add_argument("--sched-fifo", type=whole_number(0, 99), default=0, metavar="PRIO",
                   help="run SCHED_FIFO at priority 1-99, as the real DSP's firmware runs unpreempted "
                        "(needs CAP_SYS_NICE; refused: a warning and on without it; default 0: off)")
    p.set_defaults(func=main)


def finite_float(text: str) -> float:
    """argparse type: any finite number."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number: {text!r}")
    return value


def options(args: argparse.Namespace):
    """The parsed arguments as the DSP's options (SI units)."""
    from rtctl.core.units import MM, MS
    from rtctl.hil.dsp.cli import DspOptions

    from rtctl.core.units import MA
    from rtctl.hil.dsp.wiring import Wiring

    x0_m = None if args.initial_position_mm is None else args.initial_position_mm * MM
    wiring = Wiring(valve_leads_swapped=args.swap_valve_leads, encoder_reversed=args.reverse_encoder,
                    encoder_zero_counts=_zero_counts(args))
    return DspOptions(transport=args.transport, config=args.config, port=args.port, baud=args.baud,
                      interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                      node_id=args.node_id, loop_rate_hz=args.loop_rate_hz,
                      feedback_rate_hz=args.feedback_rate_hz, heartbeat_rate_hz=args.heartbeat_rate_hz,
                      watchdog_s=args.watchdog_ms * MS, initial_position_m=x0_m,
                      force_n=args.force_n, safe_action=args.safe_action, duration_s=args.duration_s, faults=tuple(args.inject),
                      seed=args.seed, sched_fifo_priority=args.sched_fifo, wiring=wiring,
                      null_bias_a=None if args.null_bias_ma is None else args.null_bias_ma * MA)


def _zero_counts(args: argparse.Namespace) -> int:
    """--encoder-zero-mm in counts of the config's encoder; ConfigError beyond what FEEDBACK carries."""
    from rtctl.commands.common import load
    from rtctl.core.schema import ConfigError
    from rtctl.core.units import MM
    from rtctl.drivers.wire.protocol import FEEDBACK

    if not args.encoder_zero_mm:
        return 0
    cfg = load(args)
    counts = round(args.encoder_zero_mm * MM / cfg.encoder.resolution_m)
    span = round(cfg.plant.stroke_m / cfg.encoder.resolution_m)
    if abs(counts) + span > FEEDBACK.field("position").raw_max:
        raise ConfigError(f"--encoder-zero-mm {args.encoder_zero_mm:g}: the readings would leave the "
                          f"24-bit position field")
    return counts


def main(args: argparse.Namespace) -> int:
    from rtctl.commands.common import error
    from rtctl.core.exit_codes import EXIT_CONFIG, EXIT_LINK
    from rtctl.core.schema import ConfigError
    from rtctl.drivers.base import DriverError
    from rtctl.hil.dsp.cli import open_dsp, serve

    o = options(args)
    try:
        core, link = open_dsp(o)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - a port, bus or fault that cannot be opened: what the user gave
        error(str(exc).strip() or type(exc).__name__)
        return EXIT_CONFIG
    try:
        serve(core, link, o)
    except (OSError, DriverError, ValueError) as exc:
        error(str(exc).strip() or type(exc).__name__)
        return EXIT_LINK
    return 0
