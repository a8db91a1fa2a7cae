"""`rtctl identify-study`: `rtctl identify` on hidden plants of the uncertainty set, with the
models it gives judged in closed loop (rtctl/studies/identification/study.py)."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, add_samples_arg, add_seed_arg, add_workers_arg


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify-study", help="how well identify does: fit hidden plants of the uncertainty "
                       "set, run S/D-Ob on the models it gives",
                       description="Draw plants from the config's uncertainty: set (a seeded Latin "
                                   "hypercube; the fit is not told them), run the identify scenario under "
                                   "PID on each and fit the model to its log as `rtctl identify` does, "
                                   "validate on a PID run of the tracking reference, then run S/D-Ob on "
                                   "the plant's step and tracking scenarios with the config's nominal "
                                   "model, the identified one and the plant itself as its model. Prints a "
                                   "Markdown table, a row per plant: true and identified flow gain, null "
                                   "bias, spool time constant and delay, the validation fit, and the "
                                   "closed-loop errors. ~20-30 s of one core per plant; rows on stderr "
                                   "as they complete.")
    add_config_arg(p)
    add_samples_arg(p, 8, "plants drawn")
    add_seed_arg(p, 2026)
    add_workers_arg(p)
    p.add_argument("--no-progress", action="store_true", help="no row on stderr as each plant completes")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import sys

    from rtctl.core.extras import require

    require("study", "rtctl identify-study")

    from rtctl.commands.common import load
    from rtctl.core.schema import ConfigError
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.identification.study import CONTROLLER, study_rows, table
    from rtctl.studies.robustness import default_workers

    config = load(args)   # checked here, before a worker reads it again
    if not config.uncertainty.ranges:
        raise ConfigError(f"{config.source}: uncertainty: the config has no uncertainty set")
    for name in ("pid", CONTROLLER):
        if name not in config.controllers:
            raise ConfigError(f"{config.source}: controllers: no section for {name!r}")
    for name in ("identify", "tracking", "step"):
        load_scenario(name, config.plant.stroke_m)
    rows = []
    for row in study_rows(config.source, args.samples, args.seed, workers=args.workers or default_workers(),
                          with_true_model=True):
        rows.append(row)
        if not args.no_progress:
            print(table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print(table(rows))
    return 0
