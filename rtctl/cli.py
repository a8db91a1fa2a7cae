"""`rtctl` command line: parses, dispatches, and turns every failure into one line + exit code.

Exit codes: 0 ok, 1 internal error, 2 bad config/scenario/usage, 3 link or device failure,
4 the run stopped on a fault.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from rtctl import __version__
from rtctl.commands.common import error
from rtctl.core.exit_codes import EXIT_CONFIG, EXIT_INTERNAL, EXIT_LINK, EXIT_OK
from rtctl.core.text import first_line

# Subcommand modules under rtctl.commands, in the order `rtctl --help` lists them.
COMMANDS: tuple[str, ...] = ("run", "ctl", "commission", "hil", "compare", "robustness", "report", "identify", "identify_study",
                             "tune", "tune_robust", "dsp", "conformance", "init", "check_config", "list", "dbc", "completion")

DESCRIPTION = ("rtctl controls the hydraulic servo of a USV water-jet nozzle in real time (PID, SMC S-Ob or "
               "SMC S/D-Ob) and studies it on a simulated plant. `run` drives the servo through its DSP "
               "board (or the simulated plant) and `ctl` talks to the running controller; `hil`, `compare` "
               "and `robustness` (with `report`) run the controllers on the simulated plant, one rig or "
               "many; `identify` fits the plant's model to a logged run; `identify-study`, `tune` and "
               "`tune-robust` are the studies behind the shipped model and gains; `dsp` plays the DSP "
               "board for testing without the hardware.")
EPILOG = ("`rtctl COMMAND --help` describes each command; `rtctl list` names the scenarios, controllers, "
          "faults, drivers and configs. Exit codes: 0 ok, 1 internal error, 2 bad config, scenario or "
          "arguments, 3 link or device failure, 4 the run stopped on a fault.")


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr (exit 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_CONFIG, f"{self.prog}: error: {first_line(message, 'bad arguments')} "
                               f"(`{self.prog} --help` shows the usage)\n")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default unless it has none (None/False) or its help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text or action.default == []:
            return text
        return super()._get_help_string(action)


def _add_loudness(parser: argparse.ArgumentParser, default: object) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="store_true", default=default, help="debug messages on stderr")
    group.add_argument("-q", "--quiet", action="store_true", default=default,
                       help="warnings and errors only on stderr")


def _apply_formatter(parser: argparse.ArgumentParser, depth: int = 0) -> None:
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                if depth == 0:   # `rtctl hil -q` as well as `rtctl -q hil`
                    _add_loudness(child, argparse.SUPPRESS)
                _apply_formatter(child, depth + 1)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="rtctl", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"rtctl {__version__}")
    _add_loudness(parser, False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"rtctl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"rtctl.commands.{name}":
                continue
            raise
        module.add_parser(sub)
    _apply_formatter(parser)
    return parser


def setup_logging(verbose: bool, quiet: bool) -> None:
    """stderr logging: INFO by default, DEBUG with -v, WARNING with -q."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(stream=sys.stderr, level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(argv: Sequence[str] | None = None) -> int:
    from rtctl.drivers.base import DriverError
    from rtctl.core.schema import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    args.root_parser = parser   # `rtctl completion` describes the whole command line
    setup_logging(args.verbose, args.quiet)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        error(str(exc))
        return EXIT_CONFIG
    except DriverError as exc:
        error(str(exc))
        return EXIT_LINK
    except KeyboardInterrupt:
        error("interrupted")
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback for users
        if os.environ.get("RTCTL_DEBUG"):
            raise
        error(f"internal error: {type(exc).__name__}: {exc} (RTCTL_DEBUG=1 shows the traceback)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
