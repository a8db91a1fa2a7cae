"""`rtctl tune-robust`: judge a candidate's gains on many rigs of the uncertainty set
(rtctl/studies/tuning_robust.py)."""

from __future__ import annotations

import argparse

from rtctl.commands.common import (add_config_arg, add_duration_arg, add_overwrite_arg, add_samples_arg, add_seed_arg,
                                   add_workers_arg, whole_number)
from rtctl.controllers import CONTROLLER_NAMES

DEFAULT_SCENARIOS = ("step", "tracking")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune-robust", help="the worst-case tuning study: a candidate's gains over the "
                       "uncertainty set, as one objective",
                       description="Run each controller and scenario on a seeded Latin hypercube of rigs "
                                   "drawn from the config's uncertainty: set, with the controllers "
                                   "designed on its model: section, and print per controller and "
                                   "scenario p50/p95/worst of max error, final-window RMS error, IAE and "
                                   "sum |du|, the failed runs (fault, runaway, soft-limit contact, lost "
                                   "reference) and the objective a search minimises (the p95s over their "
                                   "targets plus a penalty per failure). --set and --model change one gain "
                                   "or one key of the nominal model, so every step of a search is a "
                                   "command that reruns. --log keeps every run as a JSON line (--first "
                                   "resumes, --summarise reads it back); --out writes the result as JSON.")
    add_config_arg(p)
    p.add_argument("--controller", action="append", choices=CONTROLLER_NAMES,
                   help="controller (repeatable; default: all three)")
    p.add_argument("--scenario", action="append", help="a shipped scenario's name (rtctl list scenarios) or "
                   f"a YAML path (repeatable; default: {', '.join(DEFAULT_SCENARIOS)})")
    add_samples_arg(p, 32)
    add_seed_arg(p, 1)
    add_workers_arg(p)
    add_duration_arg(p, "shorten every run to S seconds, a step's final window kept (for a search; "
                     "default: each scenario's own)")
    p.add_argument("--set", action="append", default=[], metavar="CTL.KEY=VALUE",
                   help="override one key of a controller's section (repeatable; config units, e.g. "
                        "smc-sdob.observer.lipschitz_m_s3=5e4)")
    p.add_argument("--model", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key of the nominal model: section (repeatable; e.g. rated_flow_l_min=6.0)")
    p.add_argument("--nominal", action="store_true", help="run on the documented plant only, not the samples")
    p.add_argument("--first", type=whole_number(0), default=0, metavar="K",
                   help="start at sample K (to go on with a campaign cut short; with --log)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--out", metavar="FILE", help="also write the JSON object to FILE")
    p.add_argument("--log", metavar="FILE", help="append one JSON line per run to FILE as it completes")
    p.add_argument("--summarise", metavar="FILE", help="summarise the runs of a --log FILE instead of running")
    add_overwrite_arg(p, "--out; --log is appended to, to go on with a campaign")
    p.add_argument("--no-progress", action="store_true", help="no run count on stderr")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.core.extras import require
    from rtctl.core.schema import ConfigError

    require("study", "rtctl tune-robust")
    from rtctl.core.text import dump_json
    from rtctl.studies.tuning_robust import Candidate, evaluate_candidate, parse_overrides, report_lines, \
        result_document

    overrides = {}
    for option, items in (("--set", args.set), ("--model", args.model)):
        try:
            overrides[option] = parse_overrides(items)
        except ValueError as exc:
            raise ConfigError(f"{option} {exc}") from None
    cand = Candidate(overrides["--set"], overrides["--model"])
    if args.first >= args.samples:
        raise ConfigError(f"--first {args.first}: must be below --samples ({args.samples})")
    controllers = list(dict.fromkeys(args.controller or CONTROLLER_NAMES))
    scenarios = list(dict.fromkeys(args.scenario or DEFAULT_SCENARIOS))
    _check_outputs(args)
    if args.summarise:
        runs = _read_runs(args.summarise)
    else:
        config_path = _check_campaign(args, cand, controllers, scenarios)
        from rtctl.studies.robustness import default_workers
        runs = evaluate_candidate(config_path, cand, controllers, scenarios, args.samples, args.seed,
                                  args.workers or default_workers(), args.duration_s, args.nominal,
                                  progress=not args.no_progress, log_path=args.log, first=args.first)
    doc = result_document(runs, cand, args.samples, args.seed)
    if args.out:
        _write(args.out, dump_json(doc) + "\n")
    if args.json:
        print(dump_json(doc))
    else:
        print("\n".join(report_lines(doc)))
    return 0


def _check_outputs(args: argparse.Namespace) -> None:
    from rtctl.telemetry.logfile import check_output_path

    if args.out:
        check_output_path(args.out, "--out", overwrite=args.overwrite)
    if args.log:
        if args.summarise:
            from rtctl.core.schema import ConfigError
            raise ConfigError("--log and --summarise: --summarise reads a log instead of running; give one")
        check_output_path(args.log, "--log", overwrite=True)   # appended to


def _check_campaign(args: argparse.Namespace, cand, controllers: list[str], scenarios: list[str]) -> str:
    """The config with the candidate applied, its controllers and scenarios, checked as the
    workers will build them (ConfigError before any run); the config's path for the workers."""
    from rtctl.config import check_config, default_config_path, load_config_data, parse_config, resolve_config_path
    from rtctl.core.schema import ConfigError
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.tuning_robust import candidate_data

    path = resolve_config_path(args.config or default_config_path())
    try:
        data = candidate_data(load_config_data(path, (path.resolve(),)), cand)
    except ValueError as exc:
        raise ConfigError(f"--set {exc}") from None
    config = parse_config(data, f"{path} with --set/--model" if cand.gains or cand.model else str(path))
    check_config(config)
    for name in controllers:
        if name not in config.controllers:
            raise ConfigError(f"{path}: controllers: no section for {name!r}")
    if not args.nominal and not config.uncertainty.ranges:
        raise ConfigError(f"{path}: uncertainty: the config has no uncertainty set")
    for s in scenarios:
        load_scenario(s, config.plant.stroke_m)
    return str(path)


def _read_runs(path: str):
    """The runs of a --log file (ConfigError, one line, if it is not one)."""
    import json

    from rtctl.commands.common import input_file
    from rtctl.core.schema import ConfigError
    from rtctl.studies.tuning_robust import read_log

    input_file(path, "--summarise")
    try:
        runs = read_log(path)
    except OSError as exc:
        raise ConfigError(f"--summarise {path}: cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError) as exc:
        raise ConfigError(f"--summarise {path}: not a --log of rtctl tune-robust ({exc})") from None
    if not runs:
        raise ConfigError(f"--summarise {path}: no runs in it")
    return runs


def _write(path: str, text: str) -> None:
    from rtctl.core.schema import ConfigError

    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write: {exc.strerror or exc}") from None
