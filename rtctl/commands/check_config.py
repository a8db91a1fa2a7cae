"""`rtctl check-config FILE`: validate a config (and optionally a scenario) and say so."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-config", help="validate a config file (exit 2 with one line if it is bad)",
                       description="Validate a config (every section, and every configured controller "
                                   "built as a run would) and optionally a scenario; print one ok line, "
                                   "or one line naming the file, key and problem (exit 2).")
    p.add_argument("file", help="config YAML: a path, or a shipped config's name (rtctl list configs)")
    p.add_argument("--scenario", help="also validate this scenario (name or path)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.config import check_config, load_config
    from rtctl.reference.scenario import load_scenario

    config = load_config(args.file)   # every section of rtctl.config.SECTIONS
    check_config(config)              # and what a run builds from them
    msg = (f"{args.file}: ok ({config.loop.rate_hz:g} Hz, controllers: {', '.join(config.controllers)}, "
           f"driver: {config.driver.name})")
    if args.scenario:
        scenario = load_scenario(args.scenario, config.plant.stroke_m)
        msg += f"; scenario {scenario.name}: ok"
    print(msg)
    return 0

