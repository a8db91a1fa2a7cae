"""`rtctl robustness`: every controller on Latin-hypercube samples of the uncertainty set."""

from __future__ import annotations

import argparse
import shlex
import sys

from rtctl.commands.common import (add_config_arg, add_duration_arg, add_rate_arg, add_samples_arg, add_seed_arg,
                                   add_overwrite_arg, add_workers_arg, bounded_float, load, wait_float,
                                   whole_number)
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.core.text import dump_json, format_figure


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robustness", help="run the controllers on samples of the uncertainty set "
                       "(locally or on a Dask cluster)",
                       description="Draw rigs from the config's uncertainty: set (a seeded Latin "
                                   "hypercube), run each controller and scenario on every rig with the "
                                   "controllers' model left at the documented plant, and report per "
                                   "controller the runaways, soft-limit contacts, faults and the "
                                   "p50/p95/worst of each metric beside the nominal figure. --variant "
                                   "reruns one rig; --dask runs the same campaign on a Dask cluster.")
    p.add_argument("--controller", action="append", choices=CONTROLLER_NAMES,
                   help="controller (repeatable; default: all three)")
    p.add_argument("--scenario", action="append",
                   help="scenario name in configs/scenarios/ or a YAML path (repeatable; default: step)")
    add_samples_arg(p, 200)
    add_seed_arg(p, 1)
    add_workers_arg(p)
    add_config_arg(p)
    add_rate_arg(p)
    add_duration_arg(p, "seconds per run (default: the scenario's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="write report.md, campaign.json, samples.csv and figures")
    p.add_argument("--dask", metavar="ADDRESS", help="run on this Dask distributed scheduler "
                   "(e.g. tcp://host:8786) instead of local processes")
    p.add_argument("--dask-timeout-s", type=wait_float, default=5.0, metavar="S",
                   help="seconds to wait for the scheduler (default: 5)")
    p.add_argument("--variant", metavar="K", help="rerun sample K (0..samples-1 of this --samples and "
                   "--seed) alone, or 'nominal', and print its factors and every run's summary")
    p.add_argument("--write-variant", nargs=2, metavar=("K", "FILE"),
                   help="write sample K as a config FILE for `rtctl hil --config` (and its scenarios)")
    add_overwrite_arg(p, "the --out files, --write-variant")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--envelope", action="store_true",
                   help="the safety study instead: false trips over the rigs (samples, nominal and the "
                        "set's corners) x the envelope's scenarios x --rates, and a fault-injection study "
                        "(detection latency, the nozzle's excursion after detection)")
    p.add_argument("--rates", type=_rates, metavar="HZ[,HZ...]",
                   help="--envelope: loop rates of the false-trip study (default: the config's loop.rate_hz)")
    p.add_argument("--fault-samples", type=whole_number(0, 10_000), default=20, metavar="N",
                   help="--envelope: sampled rigs of the fault-injection study, besides the nominal plant "
                        "and the corners (default: 20; 0: those alone)")
    p.add_argument("--fault-kinds", type=_fault_kinds, metavar="KIND[,KIND...]",
                   help="--envelope: the faults injected (default: all of freeze, jump, clock-freeze, "
                        "clock-rewind, stale, link-loss, valve-stuck, sign-error, observer-divergence; none: "
                        "the false-trip study alone)")
    p.set_defaults(func=main)


def _fault_kinds(text: str) -> list[str]:
    """argparse type of --fault-kinds: names of rtctl.studies.envelope_study.FAULT_KINDS."""
    from rtctl.studies.envelope_study import FAULT_KINDS

    if text.strip() == "none":
        return []
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in FAULT_KINDS]
    if bad or not kinds:
        raise argparse.ArgumentTypeError(f"{', '.join(bad) or repr(text)}: choose from {', '.join(FAULT_KINDS)}")
    return list(dict.fromkeys(kinds))


def _rates(text: str) -> list[float]:
    """argparse type of --rates: comma-separated loop rates within the loop's range."""
    from rtctl.config import LOOP_RATE_HZ_RANGE

    parse = bounded_float(*LOOP_RATE_HZ_RANGE)
    rates = [parse(part) for part in text.split(",") if part.strip()]
    if not rates:
        raise argparse.ArgumentTypeError(f"no rate in {text!r}")
    return list(dict.fromkeys(rates))


def main(args: argparse.Namespace) -> int:
    from rtctl.core.exit_codes import EXIT_CONFIG, EXIT_LINK
    from rtctl.commands.common import error
    from rtctl.studies.robustness import CampaignError, ProgressBar, default_workers, run_campaign
    from rtctl.studies.robustness_output import write_report
    from rtctl.studies.robustness_report import aggregate, text_table
    from rtctl.reference.scenario import load_scenario
    from rtctl.core.schema import ConfigError

    problem = _check_options(args)
    if problem is not None:
        return problem
    config = load(args)
    if not config.uncertainty.ranges:
        raise ConfigError(f"{config.source}: uncertainty: the config has no uncertainty set")
    controllers = list(dict.fromkeys(args.controller or CONTROLLER_NAMES))
    for name in controllers:
        if name not in config.controllers:
            raise ConfigError(f"{config.source}: controllers: no section for {name!r}")
    scenarios = [] if args.envelope else [load_scenario(s, config.plant.stroke_m) for s in dict.fromkeys(args.scenario or ["step"])]
    if args.variant is not None and not args.envelope:
        return _one_variant(args, config, scenarios, controllers)
    if args.write_variant:
        return _write_variant(args, config, scenarios)
    if args.out and not args.envelope:   # before the campaign: a report that cannot be written costs no run
        from rtctl.commands.common import check_output_files
        from rtctl.studies.plotting import require_matplotlib
        require_matplotlib("--out")
        check_output_files(args.out, ["report.md", "campaign.json", "samples.csv"], "--out", args.overwrite)
    if args.dask:
        from rtctl.studies.robustness import _import_distributed
        try:
            _import_distributed()
        except CampaignError as exc:   # an installation the option cannot use: a usage error
            error(str(exc))
            return EXIT_CONFIG
    if args.envelope:
        return _envelope(args, config, controllers)
    workers = args.workers or default_workers()
    total = len(scenarios) * len(controllers) * (args.samples + 1)
    progress = None if args.no_progress else ProgressBar(total)
    try:
        campaign = run_campaign(config, scenarios, controllers, args.samples, args.seed, workers=workers,
                                dask_address=args.dask, dask_timeout_s=args.dask_timeout_s,
                                rate_hz=args.rate_hz, duration_s=args.duration_s, progress=progress)
    except CampaignError as exc:
        error(str(exc))
        return EXIT_LINK
    agg = aggregate(campaign)
    headline = (f"{args.samples} samples of the uncertainty set of {config.source} (seed {args.seed}), "
                f"{agg['rate_hz']:g} Hz, {_where(args, workers)}: {campaign.wall_s:.1f} s")
    _show(args, agg, headline, text_table,
          lambda: write_report(campaign, agg, args.out, _command(), None if args.no_progress else _figure_done))
    return 0


def _where(args: argparse.Namespace, workers: int) -> str:
    return f"Dask at {args.dask}" if args.dask else f"{workers} local worker(s)"


def _show(args: argparse.Namespace, agg: dict, headline: str, table, write) -> None:
    """The aggregate as JSON, or the headline and the table; then --out's files (`write()`)."""
    if args.json:
        print(dump_json(agg))
    else:
        print(headline)
        print(table(agg))
    if args.out:
        paths = write()
        print(f"wrote {paths[0]} and {len(paths) - 1} more files", file=sys.stderr)


def _figure_done(done: int, total: int, name: str) -> None:
    print(f"figure {done}/{total}: {name}", file=sys.stderr, flush=True)


def _check_options(args: argparse.Namespace) -> int | None:
    """Options that exclude each other (raised), and the sampler's dependency (an exit code)."""
    from rtctl.core.exit_codes import EXIT_CONFIG
    from rtctl.commands.common import error
    from rtctl.core.schema import ConfigError

    if sum(x is not None for x in (args.variant, args.write_variant)) > 1:
        raise ConfigError("--variant and --write-variant: give one of them")
    if args.dask and args.workers:
        raise ConfigError("--workers: the local process count; with --dask the cluster's workers run the tasks")
    if args.envelope and (args.variant is not None or args.write_variant or args.scenario
                          or args.duration_s is not None or args.rate_hz is not None):
        raise ConfigError("--envelope runs its own scenarios, rigs and --rates; drop --scenario, "
                          "--duration-s, --rate-hz, --variant and --write-variant")
    if not args.envelope and (args.rates is not None or args.fault_samples != 20 or args.fault_kinds is not None):
        raise ConfigError("--rates, --fault-samples and --fault-kinds belong to --envelope")
    if args.dask and (args.variant is not None or args.write_variant):
        raise ConfigError("--dask runs a campaign; --variant/--write-variant run one sample here")
    from rtctl.core.extras import missing

    if missing("study"):   # the sampler's dependency, checked before any work
        error(f"rtctl robustness needs {', '.join(missing('study'))}, which is not installed: "
              "pip install 'rtctl[study]'")
        return EXIT_CONFIG
    return None


def _envelope(args: argparse.Namespace, config, controllers: list[str]) -> int:
    """`--envelope`: both campaigns of rtctl.studies.envelope_study, a table and the report."""
    from rtctl.commands.common import error
    from rtctl.core.schema import ConfigError
    from rtctl.core.exit_codes import EXIT_LINK
    from rtctl.studies.envelope_report import aggregate, text_table, write_report
    from rtctl.studies.envelope_study import plan, run_envelope
    from rtctl.studies.robustness import CampaignError, ProgressBar, default_workers

    _check_out(args)
    lo, hi = config.envelope.loop_rate_hz
    for rate in args.rates or []:
        if not lo <= rate <= hi:
            raise ConfigError(f"--rates: {rate:g} Hz lies outside the envelope's {lo:g}-{hi:g} Hz "
                              f"(envelope.loop_rate_hz of {config.source})")
    study = plan(config, controllers, args.samples, args.seed, args.rates or [config.loop.rate_hz],
                 min(args.fault_samples, args.samples), args.fault_kinds)
    workers = args.workers or default_workers()
    progress = None if args.no_progress else ProgressBar(len(study.tasks))
    try:
        run_envelope(study, workers=workers, dask_address=args.dask, dask_timeout_s=args.dask_timeout_s,
                     progress=progress)
    except CampaignError as exc:
        error(str(exc))
        return EXIT_LINK
    agg = aggregate(study)
    headline = (f"envelope study of {config.source} (seed {args.seed}), {_where(args, workers)}: "
                f"{len(study.tasks)} runs, {study.wall_s:.1f} s")
    _show(args, agg, headline, text_table, lambda: write_report(study, agg, args.out, _command()))
    return 0


def _command() -> str:
    """The command line as the user gave it, for the report."""
    return "rtctl robustness " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 1 and sys.argv[1] == "robustness" else "rtctl robustness"


def _check_out(args: argparse.Namespace) -> None:
    """An --out directory that cannot be written is refused before any run."""
    if args.out:
        from rtctl.telemetry.logfile import check_output_dir
        check_output_dir(args.out, "--out")


def _one_variant(args, config, scenarios, controllers) -> int:
    from rtctl.studies.robustness import make_tasks, run_task, select_variant

    variant = select_variant(config, scenarios[0], args.variant, args.samples, args.seed)
    runs = []
    for sc in scenarios:
        v = select_variant(config, sc, args.variant, args.samples, args.seed)
        for task in make_tasks(config, sc, controllers, [v], rate_hz=args.rate_hz, duration_s=args.duration_s):
            runs.append(run_task(task))
    out = {"sample": "nominal" if variant.index < 0 else variant.index, "samples": args.samples,
           "seed": args.seed, "values": dict(variant.values), "factors": dict(variant.factors), "runs": runs}
    if args.json:
        print(dump_json(out))
        return 0
    print(f"sample {out['sample']} of {args.samples} (seed {args.seed}) of {config.source}")
    for name, value in variant.values.items():
        fac = variant.factors.get(name)
        print(f"  {name:24s} {value:.6g}" + (f"  (x{fac:.4g})" if fac is not None else ""))
    for r in runs:
        print(f"{r['controller']} on {r['scenario']}:")
        for key, value in r.items():
            if key not in ("controller", "scenario", "variant"):
                print(f"  {key:24s} {format_figure(value)}")
    return 0


def _write_variant(args, config, scenarios) -> int:
    from rtctl.studies.robustness import select_variant
    from rtctl.studies.variant_export import write_variant

    from rtctl.telemetry.logfile import check_output_path

    spec, path = args.write_variant
    variant = select_variant(config, scenarios[0], spec, args.samples, args.seed)
    check_output_path(path, "--write-variant", overwrite=args.overwrite)
    written = write_variant(config, scenarios, variant, path)
    scen = [str(p) for p in written[1:]] or [sc.source for sc in scenarios]
    print(f"wrote {', '.join(str(p) for p in written)}")
    for s in scen:
        print(f"  rtctl hil --config {shlex.quote(str(written[0]))} --scenario {shlex.quote(s)} --controller NAME")
    return 0
