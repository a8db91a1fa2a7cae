"""`rtctl compare`: the paper's experiments, all three controllers side by side."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, add_overwrite_arg, add_rate_arg, load
from rtctl.core.text import dump_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="run PID, SMC S-Ob and SMC S/D-Ob on one scenario; table beside the paper",
                       description="Run the three controllers on the same simulated plant, reference and "
                                   "disturbance and print the metrics beside the paper's figures; --out "
                                   "writes the figures (needs the [plot] extra) and a Markdown report.")
    p.add_argument("--scenario", default="step", help="a shipped scenario's name (rtctl list scenarios) or a YAML path")
    add_config_arg(p)
    add_rate_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by controller")
    p.add_argument("--out", metavar="DIR", help="write PNG figures and a Markdown report to DIR")
    add_overwrite_arg(p, "the --out files")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.controllers import CONTROLLER_NAMES
    from rtctl.core.exit_codes import EXIT_FAULT
    from rtctl.studies.compare import as_json, output_names, run_compare, table, write_outputs
    from rtctl.reference.scenario import load_scenario

    config = load(args)
    scenario = load_scenario(args.scenario, config.plant.stroke_m)
    if args.out:   # before the runs: a figure that cannot be drawn or written costs no run
        from rtctl.commands.common import check_output_files
        from rtctl.studies.plotting import require_matplotlib
        require_matplotlib("--out")
        names = output_names(scenario.name, args.rate_hz or config.loop.rate_hz, list(CONTROLLER_NAMES))
        check_output_files(args.out, names, "--out", args.overwrite)
    runs = run_compare(config, scenario, rate_hz=args.rate_hz)
    if args.json:
        print(dump_json(as_json(runs)))
    else:
        first = next(iter(runs.values()))
        print(f"{scenario.name} at {first.rate_hz:g} Hz: {scenario.description}")
        print(table(runs))
    if args.out:
        write_outputs(runs, args.out, config)
    return EXIT_FAULT if any(r.result.fault for r in runs.values()) else 0
