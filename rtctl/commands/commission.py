"""`rtctl commission RIG.yaml`: bring a rig up, guided and resumable (docs/commissioning.md)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rtctl.commands.common import bounded_float

DEFAULT_REALTIME_S = 10.0   # 10^4 wake-ups at 1 kHz: the p99.9 is ten of them, the max one of many


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.commission import STEPS

    p = sub.add_parser("commission", help="bring a new rig up step by step; results into its config",
                       description="Guided, resumable bring-up of a rig against its board, through the "
                                   "config's own driver: the host's real-time check at the loop's rate "
                                   "and priority, the link and firmware, current polarity and encoder "
                                   "direction (a small pulse pair), the encoder's zero (homing to the "
                                   "retracted end stop), the valve's null bias at standstill, a jog in "
                                   "the stroke window. Each result is written into RIG.yaml and "
                                   "RIG.commission.json; a second run goes on where the first stopped. "
                                   "Currents stay within the safe action's hold clamp. Read "
                                   "docs/commissioning.md first: hydraulics at low pressure, E-stop at "
                                   "hand. Exit 2 for a bad config or arguments, 3 when the link fails, "
                                   "4 when a step finds the rig not as it must be.")
    p.add_argument("rig", metavar="RIG.yaml", help="the rig's own config (rtctl init writes one); updated in place")
    p.add_argument("--port", metavar="PATH", help="the driver's port (serial) or channel (can), "
                   "instead of the config's")
    p.add_argument("--yes", action="store_true", help="the E-stop is at hand and the hydraulics at low "
                   "pressure (asked on a terminal otherwise)")
    p.add_argument("--moved", choices=("extend", "retract"), help="which way the piston moved on the "
                   "polarity step's first (positive) pulse (asked on a terminal otherwise)")
    p.add_argument("--redo", action="append", choices=STEPS, default=[], help="run this step again (repeatable)")
    p.add_argument("--restart", action="store_true", help="forget every step done and start again")
    p.add_argument("--realtime-s", type=bounded_float(0.1, 600.0), default=DEFAULT_REALTIME_S, metavar="S",
                   help="length of the real-time check")
    p.add_argument("--json", action="store_true", help="print the record of every step as JSON")
    p.set_defaults(func=main)


def _prepare(args: argparse.Namespace) -> tuple:
    """Everything checked before any work: (rig path, config, limits, state path, state)."""
    from rtctl.commands.common import check_output_file, input_file
    from rtctl.commission import STEPS
    from rtctl.commission.limits import derive
    from rtctl.config import check_config, load_config
    from rtctl.core.schema import ConfigError

    rig = input_file(args.rig, "RIG.yaml")
    config = load_config(rig)
    check_config(config)
    if config.driver.name not in ("serial", "can"):
        raise ConfigError(f"{rig}: driver.type is {config.driver.name}; commissioning talks to a board "
                          f"(serial or can; rtctl init --from serial-dsp)")
    check_output_file(rig, "RIG.yaml", True)
    state_path = rig.with_name(rig.name + ".commission.json")
    check_output_file(state_path, "the commissioning record", True)
    try:
        limits = derive(config)
    except ValueError as exc:
        raise ConfigError(f"{rig}: {exc}") from None
    state = {} if args.restart or not state_path.exists() else _read_state(state_path)
    for step in args.redo:
        state.pop(step, None)
    pending = [s for s in STEPS if s not in state]
    tty = sys.stdin.isatty()
    if pending and not (args.yes or tty):
        raise ConfigError("commission moves the piston: give --yes (E-stop at hand, hydraulics at low pressure; "
                          "docs/commissioning.md) or run it on a terminal")
    if "polarity" in pending and not (args.moved or tty):
        raise ConfigError("the polarity step needs to know which way the piston moved on its first pulse: "
                          "give --moved extend|retract, or run it on a terminal")
    return rig, config, limits, state_path, state, pending


def _read_state(path: Path) -> dict:
    from rtctl.core.schema import ConfigError

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a commissioning record ({exc}); --restart starts afresh") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: not a commissioning record; --restart starts afresh")
    return data


def main(args: argparse.Namespace) -> int:
    from rtctl.commands.commission_run import run_steps, summary

    rig, config, limits, state_path, state, pending = _prepare(args)
    if pending and not args.yes and not _confirm(limits):
        return 0
    code = run_steps(args, rig, config, limits, state_path, state, pending)
    if args.json:
        print(json.dumps(state, indent=2, sort_keys=True))
    else:
        print(summary(rig, state))
    return code


def _confirm(limits) -> bool:
    from rtctl.core.units import MA

    print(f"rtctl commission drives the valve at up to {limits.current_limit_a / MA:g} mA "
          f"({limits.velocity_gain_hi_m_s_per_a * limits.current_limit_a * 1e3:.0f} mm/s at most): hydraulics at low "
          "pressure, the board's safe action zero-current, the E-stop at hand (docs/commissioning.md).")
    return input("Go on? [y/N] ").strip().lower() in ("y", "yes")


def stamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
