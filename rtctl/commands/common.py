"""Arguments and output shared by several subcommands."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from rtctl.controllers import CONTROLLER_NAMES
from rtctl.core.text import first_line


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="config YAML: a path, or a shipped config's name "
                   "(rtctl list configs) (default: the shipped testbed.yaml)")


def add_rate_arg(p: argparse.ArgumentParser) -> None:
    from rtctl.config import LOOP_RATE_HZ_RANGE

    lo, hi = LOOP_RATE_HZ_RANGE
    p.add_argument("--rate-hz", type=bounded_float(lo, hi), metavar="HZ",
                   help=f"loop rate, {lo:g}..{hi:g} (default: the config's loop.rate_hz)")


def add_controller_arg(p: argparse.ArgumentParser, default: str | None = "pid") -> None:
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default=default,
                   help=f"controller (default: {default})")


# Bounds of the campaign options (robustness, tune-robust, identify-study).
MAX_SAMPLES = 1_000_000
MAX_WORKERS = 1024


def add_samples_arg(p: argparse.ArgumentParser, default: int, what: str = "Latin-hypercube samples") -> None:
    p.add_argument("--samples", type=whole_number(1, MAX_SAMPLES), default=default, metavar="N",
                   help=f"{what} (default: {default})")


def add_seed_arg(p: argparse.ArgumentParser, default: int, what: str = "sampling seed") -> None:
    p.add_argument("--seed", type=whole_number(0), default=default, metavar="S", help=f"{what} (default: {default})")


def add_workers_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=whole_number(1, MAX_WORKERS), metavar="K",
                   help="local worker processes (default: the CPUs available)")


def add_duration_arg(p: argparse.ArgumentParser, what: str, parse=None) -> None:
    """`--duration-s S` (seconds; by default at most a scenario's longest duration_s)."""
    p.add_argument("--duration-s", type=parse or duration_float, metavar="S", help=what)


MAX_RUN_S = 1e9
"""The longest `rtctl run --duration-s` (31.7 years; without it the daemon runs until stopped).
The loop's deadlines are monotonic-clock floats: at 1e9 s their resolution is 0.12 us, still
finer than the 1 us its latency is kept to (beyond ~8.6e9 s it is coarser than 1 us), and
1e308 overflowed the deadline's arithmetic (OverflowError, exit 1)."""
MAX_WAIT_S = 3600.0
"""The longest a command waits on another party (`robustness --dask-timeout-s`): an hour, like
`ctl --timeout`; 1e308 waited for ever."""


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return value


def bounded_float(lo: float, hi: float):
    """argparse type: a finite number in (0, hi] and >= lo (argparse exits 2 on anything else)."""
    def parse(text: str) -> float:
        value = positive_float(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie within {lo:g}..{hi:g}: {text!r}")
        return value
    parse.__name__ = "number"   # argparse names the type in its message
    return parse


def whole_number(lo: int, hi: int | None = None):
    """argparse type: an integer >= lo (and <= hi when given)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if hi is None and n < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {n}")
        if hi is not None and not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"must be {lo}..{hi}, got {n}")
        return n
    return parse


def run_duration_float(text: str) -> float:
    """argparse type of `rtctl run --duration-s`: seconds, at most MAX_RUN_S."""
    return bounded_float(0.0, MAX_RUN_S)(text)


def wait_float(text: str) -> float:
    """argparse type of a timeout: seconds, at most MAX_WAIT_S."""
    return bounded_float(0.0, MAX_WAIT_S)(text)


def duration_float(text: str) -> float:
    """argparse type of `--duration-s`: seconds, at most a scenario's longest duration_s."""
    from rtctl.reference.scenario import MAX_TIME_S

    return bounded_float(0.0, MAX_TIME_S)(text)


def load(args: argparse.Namespace):
    """The config named by --config (or the default)."""
    from rtctl.config import default_config_path, load_config

    return load_config(args.config or default_config_path())


def error(message: str) -> None:
    """The one line a user sees for a failure."""
    print(f"rtctl: {first_line(message, 'unknown error')}", file=sys.stderr)


def input_file(path: str, what: str = "") -> Path:
    """`path` as a readable regular file, or a ConfigError (one line, headed by the option
    `what` when given) saying why not."""
    from rtctl.core.schema import ConfigError

    name = f"{what} {path}" if what else str(path)
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{name}: file not found")
    if p.is_dir():
        raise ConfigError(f"{name}: is a directory, not a file")
    if not p.is_file():
        raise ConfigError(f"{name}: not a regular file")
    if not os.access(p, os.R_OK):
        raise ConfigError(f"{name}: not readable")
    return p


MAX_JSON_BYTES = 256 << 20


def read_json(path: str, what: str = "") -> object:
    """The JSON document of file `path` (ConfigError, one line, if it is not one)."""
    import json

    from rtctl.core.schema import ConfigError

    p = input_file(path, what)
    name = f"{what} {path}" if what else str(path)
    try:
        if p.stat().st_size > MAX_JSON_BYTES:
            raise ConfigError(f"{name}: larger than {MAX_JSON_BYTES >> 20} MiB; not a file of rtctl's")
        return json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, ValueError) as exc:   # JSONDecodeError is a ValueError
        raise ConfigError(f"{name}: not JSON: {exc}") from None


def check_figure_path(path: str, what: str) -> None:
    """ConfigError (one line) unless matplotlib can write a figure in the format `path` names
    (checked before the run: `x.txt` failed after it)."""
    from matplotlib.backend_bases import FigureCanvasBase

    from rtctl.core.schema import ConfigError

    kinds = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix not in kinds:
        raise ConfigError(f"{what} {path}: not a figure format matplotlib writes; one of "
                          f"{', '.join('.' + k for k in sorted(kinds))}")


# -- outputs: one policy (an existing file is refused unless --overwrite), checked before any work

def add_overwrite_arg(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--overwrite", action="store_true", help=f"replace existing output files ({what}); "
                   "without it an existing file is refused before any work")


def check_output_file(path: str | Path, what: str, overwrite: bool) -> Path:
    """`path` can be created (or, with `overwrite`, replaced): ConfigError (one line) if not."""
    from rtctl.telemetry.logfile import check_output_path

    return check_output_path(path, what, overwrite=overwrite)


def check_output_files(directory: str | Path, names: list[str], what: str, overwrite: bool) -> Path:
    """Directory `directory` (created if needed) can take the files `names`: each is new, or
    `overwrite` is given. ConfigError (one line, naming the first existing file) if not."""
    from rtctl.telemetry.logfile import check_output_dir

    d = check_output_dir(directory, what)
    for name in names:
        check_output_file(d / name, what, overwrite)
    return d
