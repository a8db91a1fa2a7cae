"""`rtctl run`: the controller daemon, in real time, on a driver (loopback by default)."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, add_duration_arg, run_duration_float


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.drivers.registry import DRIVER_NAMES
    from rtctl.controllers import CONTROLLER_NAMES

    p = sub.add_parser("run", help="run the controller daemon (real time; control socket, CSV log)",
                       description="Run the control loop in real time until SIGTERM/SIGINT, "
                                   "`rtctl ctl stop` or --duration-s. Logs go to stderr.")
    add_config_arg(p)
    p.add_argument("--driver", choices=DRIVER_NAMES,
                   help="transport (default: the config's driver.type; loopback when none)")
    p.add_argument("--port", metavar="PATH", help="the driver's port (serial) or channel (can)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES,
                   help="controller at start (default: the config's daemon.controller, else pid)")
    p.add_argument("--log", metavar="CSV", help="write every cycle to this CSV (default: telemetry.log_path); "
                   "strftime fields such as %%Y%%m%%dT%%H%%M%%SZ take the UTC start; rotated every "
                   "telemetry.rotate_mb; an existing file is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true", help="replace an existing log file")
    add_duration_arg(p, "stop after S seconds (default: run until stopped)", run_duration_float)
    p.add_argument("--socket", metavar="PATH", help="control socket (default: the config's daemon.socket_path)")
    p.add_argument("--initial-position-mm", type=float, metavar="MM",
                   help="loopback only: where the simulated piston starts (default: daemon.loopback_"
                        "initial_position_mm, else mid-stroke)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import logging
    import sys

    from rtctl.commands.common import load
    from rtctl.core.units import MM
    from rtctl.daemon.parts import RunOptions
    from rtctl.daemon.service import run_daemon

    logging.basicConfig(stream=sys.stderr, level=logging.INFO,   # no-op when rtctl -v/-q set it
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    config = load(args)
    x0 = args.initial_position_mm * MM if args.initial_position_mm is not None else None
    options = RunOptions(driver=args.driver, port=args.port, controller=args.controller, log_path=args.log,
                         duration_s=args.duration_s, socket_path=args.socket, initial_position_m=x0,
                         overwrite=args.overwrite)
    return run_daemon(config, options)
