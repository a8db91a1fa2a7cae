"""`rtctl hil`: close the loop on the built-in loopback plant and report the paper's metrics."""

from __future__ import annotations

import argparse

from rtctl.commands.common import (add_config_arg, add_controller_arg, add_rate_arg, dump_json,
                                   duration_float, format_value, load)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="run a scenario on the simulated plant (loopback HIL)")
    add_controller_arg(p)
    p.add_argument("--scenario", default="step", help="scenario name in configs/scenarios/ or a YAML path")
    add_config_arg(p)
    add_rate_arg(p)
    p.add_argument("--duration", type=duration_float, help="seconds (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="run against the wall clock instead of simulated time")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.add_argument("--log", metavar="CSV", help="write one row per cycle")
    p.add_argument("--plot", metavar="PNG", help="plot reference, position, error and current")
    p.add_argument("--inject", metavar="FAULT@SECONDS[:DURATION]", action="append", default=[],
                   type=fault_spec, help="inject a fault into the loopback plant (repeatable); FAULT: "
                   "link-loss, rx-drop, tx-drop, corrupt, stale, freeze, jump, nan, overrun, dsp-stall")
    p.set_defaults(func=main)


def fault_spec(text: str):
    """argparse type of --inject: a rtctl.drivers.faults.FaultSpec (usage error, exit 2, if bad)."""
    from rtctl.drivers.faults import parse_fault

    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(args: argparse.Namespace) -> int:
    from rtctl.cli import EXIT_FAULT, error
    from rtctl.scenario import load_scenario
    from rtctl.session import run_hil
    from rtctl.telemetry import write_csv

    config = load(args)
    scenario = load_scenario(args.scenario, config.plant.stroke_m)
    run = run_hil(config, scenario, args.controller, rate_hz=args.rate_hz, duration_s=args.duration,
                  realtime=args.realtime, faults=args.inject)
    if args.log:
        write_csv(args.log, run.recorder.columns, run.recorder.rows())
    if args.plot:
        from rtctl.plotting import plot_runs
        plot_runs([run], args.plot)
    summary = run.summary()
    if args.json:
        print(dump_json(summary))
    else:
        print(f"{run.controller} on {scenario.name} ({run.rate_hz:g} Hz, {scenario.description})")
        for key, value in summary.items():
            if key not in ("controller", "scenario", "rate_hz", "faults"):
                print(f"  {key:24s} {format_value(value)}")
        for f in run.faults:
            print(f"  inject {f['fault']}@{f['at_s']:g}: " + (
                f"{f['cause']} at cycle {f['cycle']}, safe current after {f['cycles_to_safe']} cycles"
                if f["cause"] else "no fault latched"))
    if run.result.fault is not None:
        error(f"fault at cycle {run.result.fault_cycle}: {run.result.fault}; valve set to the safe current")
        return EXIT_FAULT
    return 0
