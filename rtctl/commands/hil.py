"""`rtctl hil`: close the loop on the built-in loopback plant and report the paper's metrics."""

from __future__ import annotations

import argparse

from rtctl.commands.common import (add_config_arg, add_controller_arg, add_duration_arg, add_overwrite_arg,
                                   add_rate_arg, load)
from rtctl.core.text import dump_json, format_figure


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="run a scenario on the simulated plant (loopback HIL)",
                       description="Close the loop on the built-in simulated plant (the loopback driver) "
                                   "for one scenario and print its metrics; simulated time unless "
                                   "--realtime. Exit 4 when a fault latched (the valve went to the safe "
                                   "current). `rtctl list` names the scenarios and faults.")
    add_controller_arg(p)
    p.add_argument("--scenario", default="step", help="a shipped scenario's name (rtctl list scenarios) or a YAML path")
    add_config_arg(p)
    add_rate_arg(p)
    add_duration_arg(p, "seconds (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="run against the wall clock instead of simulated time")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.add_argument("--log", metavar="CSV", help="write one row per cycle (`#` metadata lines, then the "
                   "columns of the daemon's log; an existing file is refused unless --overwrite)")
    add_overwrite_arg(p, "--log, --plot")
    p.add_argument("--plot", metavar="PNG", help="plot reference, position, error and current "
                   "(needs the [plot] extra: matplotlib)")
    p.add_argument("--inject", metavar="FAULT@SECONDS[:DURATION]", action="append", default=[],
                   type=fault_spec, help="inject a fault into the loopback plant (repeatable); FAULT: "
                   "link-loss, rx-drop, tx-drop, corrupt, stale, freeze, jump, nan, overrun, dsp-stall")
    p.set_defaults(func=main)


def fault_spec(text: str):
    """argparse type of --inject: a rtctl.hil.plant.faults.FaultSpec (usage error, exit 2, if bad)."""
    from rtctl.hil.plant.faults import parse_fault

    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(args: argparse.Namespace) -> int:
    from rtctl.core.exit_codes import EXIT_FAULT
    from rtctl.commands.common import error
    from rtctl.reference.scenario import load_scenario

    config = load(args)
    scenario = load_scenario(args.scenario, config.plant.stroke_m)
    _check_injections(args.inject, args.duration_s or scenario.duration_s)
    # Every output checked (and the log created) before the run: a bad path costs no run.
    if args.plot:
        from rtctl.commands.common import check_figure_path, check_output_file
        from rtctl.studies.plotting import require_matplotlib
        require_matplotlib("--plot")
        check_output_file(args.plot, "--plot", args.overwrite)
        check_figure_path(args.plot, "--plot")
    run = _run_logged(args, config, scenario)
    if args.plot:
        from rtctl.studies.plotting import plot_runs
        plot_runs([run], args.plot, config=config)
    _print_run(run, scenario, args.json)
    if run.runaway is not None:
        rw = run.runaway
        taken = (f"; {run.fallback['controller']} took over" if run.fallback is not None
                 and run.fallback["cycle"] == rw["cycle"] else "")
        error(f"runaway at cycle {rw['cycle']} (t = {rw['t_s']:.3f} s): {rw['cause']}{taken}")
    if run.result.fault is not None:
        error(f"fault at cycle {run.result.fault.cycle}: {run.result.fault}; valve set to the safe current")
        return EXIT_FAULT
    return 0


def _check_injections(faults, run_s: float) -> None:
    """A fault that starts at or after the run's end would never be injected: a usage error."""
    from rtctl.core.schema import ConfigError

    for f in faults:
        if f.start_s >= run_s:
            raise ConfigError(f"--inject {f}: starts at {f.start_s:g} s, but the run lasts {run_s:g} s")


def _run_logged(args: argparse.Namespace, config, scenario):
    """The HIL run, with its telemetry written to --log (created before the run, removed if
    the run or the writing fails: no half log left behind)."""
    import time

    from rtctl.telemetry.logfile import log_metadata, open_log, remove_quietly, write_header
    from rtctl.studies.hil_run import run_hil
    from rtctl.telemetry.records import csv_header, csv_scales, write_csv_rows

    log_file = open_log(args.log, overwrite=args.overwrite) if args.log else None
    try:
        if log_file is not None:
            from rtctl.telemetry.writer import log_ring
            meta = log_metadata(command="hil", config_source=config.source, controller=args.controller,
                                rate_hz=args.rate_hz or config.loop.rate_hz,
                                scenario=f"{scenario.name} ({scenario.source})", driver="loopback",
                                start_s=time.time())
            write_header(log_file, meta, csv_header(log_ring(2).columns), name=f"log {args.log}")
        run = run_hil(config, scenario, args.controller, rate_hz=args.rate_hz, duration_s=args.duration_s,
                      realtime=args.realtime, faults=args.inject, log=log_file is not None)
        if log_file is not None and run.ring is not None:
            ring = run.ring
            try:
                write_csv_rows(log_file, ring.expand(ring.take(ring.available())), csv_scales(ring.columns))
                log_file.close()
            except OSError as exc:
                from rtctl.core.schema import ConfigError
                raise ConfigError(f"log {args.log}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        if log_file is not None:
            try:
                log_file.close()
            except OSError:
                pass
            remove_quietly([args.log])
        raise
    return run


def _print_run(run, scenario, as_json: bool) -> None:
    """The run's summary: JSON, or a line a metric and a line an injected fault."""
    summary = run.summary()
    if as_json:
        print(dump_json(summary))
        return
    print(f"{run.controller} on {scenario.name} ({run.rate_hz:g} Hz, {scenario.description})")
    for key, value in summary.items():
        if key not in ("controller", "scenario", "rate_hz", "faults", "runaway", "fallback"):
            print(f"  {key:24s} {format_figure(value)}")
    for f in run.faults:
        print(f"  inject {f['fault']}@{f['at_s']:g}: " + (
            f"{f['cause']} at cycle {f['cycle']}, safe current after {f['cycles_to_safe']} cycles"
            if f["cause"] else "no fault latched"))
