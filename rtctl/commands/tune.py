"""`rtctl tune`: the tuning study of the SMC gains on the documented plant (rtctl/studies/tuning.py)."""

from __future__ import annotations

import argparse

from rtctl.commands.common import add_config_arg, add_rate_arg


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="the SMC gains' tuning study: one change at a time on the simulated plant",
                       description="Check the config's smc-sdob state observer + DOB pair at the loop rate "
                                   "on the nominal model, then run the step and tracking scenarios on the "
                                   "simulated plant (the documented one) with the config's smc-sob and "
                                   "smc-sdob gains and with one change at a time (switching term, observer "
                                   "sub-steps and spool-lag model, L, the paper's observer variant, surface, "
                                   "c3, DOB bandwidth). Prints a line per case as it completes: rise time, "
                                   "steady-state and max error, sum |du|, end-stop hits. Writes nothing; "
                                   "a few minutes (--quick: the switching terms only).")
    add_config_arg(p)
    add_rate_arg(p)
    p.add_argument("--quick", action="store_true", help="the configured gains and switching terms only")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.config import default_config_path
    from rtctl.core.extras import require

    require("study", "rtctl tune")
    from rtctl.studies.tuning import study_lines

    for line in study_lines(args.config or default_config_path(), args.rate_hz, args.quick):
        print(line, flush=True)
    return 0
