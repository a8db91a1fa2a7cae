"""Hostile numeric arguments: `--rate-hz`, `--duration-s`, `--inject FAULT@T[:D]` and `ctl --timeout-s`
are checked by the argument parser (exit 2, one line) before anything is built or allocated.

Regression test of issue 11, row 8 (`--rate-hz 1e9`, `--duration-s 1e308`, `--inject
jump@1e308` gave MemoryError / OverflowError, exit 1). The fuzz feeds the parser numbers of
every size and text that is not a number; whatever it accepts must lie in the documented
range, and a short run with it must finish within its bound.
"""

from __future__ import annotations

import functools
import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples, hostile, run_cli, run_main
from rtctl.cli import build_parser

HOSTILE = settings(max_examples=examples(300))


@pytest.mark.parametrize("args", [
    ("hil", "--rate-hz", "1e9"), ("hil", "--rate-hz", "1e-9"), ("hil", "--rate-hz", "nan"),
    ("hil", "--duration-s", "1e308"), ("hil", "--duration-s", "inf"), ("hil", "--duration-s", "-1"),
    ("hil", "--inject", "jump@1e308"), ("hil", "--inject", "overrun@1:1e308"), ("hil", "--inject", "nan@nan"),
    ("compare", "--rate-hz", "1e9"), ("ctl", "--timeout-s", "1e308", "status"),
])
def test_absurd_numbers_are_usage_errors_before_any_work(args):
    t0 = time.monotonic()
    proc = run_main(*args)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-300:])
    assert "error: argument" in proc.stderr and "Traceback" not in proc.stderr
    assert time.monotonic() - t0 < 20.0


def test_rate_and_duration_within_range_but_too_many_cycles_is_refused_before_allocation():
    proc = run_main("hil", "--rate-hz", "20000", "--duration-s", "3600")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "cycles" in proc.stderr, proc.stderr


NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["1e308", "1e-308", "-0", "0", "1e9", "1e400", "nan", "-inf", "0x10", "1_000", "",
                     " ", "1e", "e5", "50", "20000", "3600", "3600.0001", "1" * 400]),
    st.text(max_size=12))


@functools.cache
def parser():
    """One parser for every example (parse_args leaves it unchanged; building it is most of an
    example's time)."""
    return build_parser()


def parse(argv: list[str]):
    try:
        return parser().parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 2
        return None


@HOSTILE
@given(value=NUMBER_TEXT, which=st.sampled_from(["--rate-hz", "--duration-s", "inject-start",
                                                 "inject-duration", "--timeout-s"]))
def test_fuzz_numeric_arguments(capsys, value, which):
    from rtctl.config import LOOP_RATE_HZ_RANGE
    from rtctl.hil.plant.faults import MAX_FAULT_TIME_S
    from rtctl.reference.scenario import MAX_TIME_S

    with hostile(f"cli: {which}"):
        if which == "inject-start":
            argv = ["hil", "--inject", f"jump@{value}"]
        elif which == "inject-duration":
            argv = ["hil", "--inject", f"rx-drop@0.1:{value}"]
        elif which == "--timeout-s":
            argv = ["ctl", "--timeout-s", value, "status"]
        else:
            argv = ["hil", which, value]
        args = parse(argv)
        err = capsys.readouterr().err
        if args is None:
            assert "Traceback" not in err and "error: argument" in err
            return
        if which == "--rate-hz":
            assert LOOP_RATE_HZ_RANGE[0] <= args.rate_hz <= LOOP_RATE_HZ_RANGE[1]
        elif which == "--duration-s":
            assert 0 < args.duration_s <= MAX_TIME_S
        elif which == "--timeout-s":
            assert 0 < args.timeout_s <= 3600
        else:
            (spec,) = args.inject
            assert 0 <= spec.start_s <= MAX_FAULT_TIME_S
            assert spec.duration_s > 0 and (math.isinf(spec.duration_s) or spec.duration_s <= MAX_FAULT_TIME_S)


@settings(max_examples=examples(12))
@given(rate=st.sampled_from(["50", "333.3", "1000", "5000", "20000"]),
       start=st.sampled_from(["0", "0.05", "3600"]))
def test_accepted_arguments_give_a_run_that_ends(rate, start):
    """What the parser accepts runs (in process) and ends: a 0.2 s tracking run. A fault
    injected at or after the run's end would never happen: exit 2 before the run (issue 22 row 20)."""
    from rtctl.cli import main

    with hostile("cli: accepted numbers run"):
        t0 = time.monotonic()
        rc = main(["hil", "--scenario", "tracking", "--rate-hz", rate, "--duration-s", "0.2",
                   "--inject", f"jump@{start}", "--json"])
        assert rc in ((2,) if float(start) >= 0.2 else (0, 4)) and time.monotonic() - t0 < 60.0


def test_as_a_user_runs_it():
    """One of the above in a fresh interpreter: exit 2 and the usage line, no traceback."""
    proc = run_cli("hil", "--rate-hz", "1e9", "--duration-s", "1e308", timeout=60)
    assert proc.returncode == 2 and "error: argument --rate-hz" in proc.stderr and "Traceback" not in proc.stderr
