"""`rtctl` command line: parses, dispatches, and turns every failure into one line + exit code.

Exit codes: 0 ok, 1 internal error, 2 bad config/scenario/usage, 3 link or device failure,
4 the run stopped on a fault.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from rtctl import __version__

# Subcommand modules under rtctl.commands, in the order `rtctl --help` lists them.
COMMANDS: tuple[str, ...] = ("hil", "compare", "robustness", "run", "ctl", "check_config")

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_LINK, EXIT_FAULT = 0, 1, 2, 3, 4


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"rtctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"rtctl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"rtctl.commands.{name}":
                continue
            raise
        module.add_parser(sub)
    return parser


def error(message: str) -> None:
    """The one line a user sees for a failure."""
    first = message.strip().splitlines()[0] if message.strip() else "unknown error"
    print(f"rtctl: {first}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    from rtctl.drivers.base import DriverError
    from rtctl.schema import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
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
