"""`rtctl report CAMPAIGN.json`: a robustness campaign's results as Markdown table rows."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="print a robustness campaign's headline results as a Markdown table",
                       description="Read the results of a robustness campaign (the JSON of `rtctl "
                                   "robustness --json`, or the campaign.json its --out DIR writes) and "
                                   "print a Markdown table: for each experiment, metric and controller "
                                   "of the README's over-the-set results, the nominal figure, p50, p95 "
                                   "and worst over the samples, the samples with a runaway or soft-limit "
                                   "contact, and the paper's figure. --all: every scenario and metric "
                                   "the campaign has. Runs nothing.")
    p.add_argument("campaign", metavar="CAMPAIGN.json", help="a campaign's JSON (rtctl robustness --json or --out)")
    p.add_argument("--all", action="store_true", help="every scenario, controller and metric of the campaign "
                   "(the table of report.md) instead of the headline rows")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.commands.common import read_json
    from rtctl.core.schema import ConfigError
    from rtctl.studies.robustness_report import check_campaign, headline_table, markdown_table

    agg = read_json(args.campaign)
    try:
        check_campaign(agg)
    except ValueError as exc:
        raise ConfigError(f"{args.campaign}: not the results of `rtctl robustness` ({exc})") from None
    print(markdown_table(agg) if args.all else headline_table(agg))
    return 0
