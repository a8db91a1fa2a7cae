"""Shared fixtures: the shipped config and scenarios, and a runner for the CLI as a user runs it."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
# The scenario names the package ships, from the folder itself (so a new scenario needs no test edit).
SHIPPED_SCENARIOS = sorted(p.stem for p in (CONFIGS / "scenarios").glob("*.yaml"))


@functools.cache
def shipped_config():
    """The shipped configs/testbed.yaml, loaded by the project's loader (SI)."""
    from rtctl.config import load_config

    return load_config(CONFIGS / "testbed.yaml")


@pytest.fixture(scope="session")
def testbed_config():
    return shipped_config()


def run_cli(*args: str, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`python -m rtctl ARGS` in a subprocess, as a user would run it."""
    env = dict(os.environ)
    env.pop("RTCTL_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "rtctl", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or ROOT, env=env)


# --- fault-injection suite (tests/test_faults_suite.py): a summary table at the end of the run ---
# Rows of (transport, fault, time to the safe state, logged cause), added by the suite's tests.
FAULT_TABLE: list[tuple[str, str, str, str]] = []


def pytest_terminal_summary(terminalreporter):
    if not FAULT_TABLE:
        return
    rows = [("transport", "fault", "time to safe state", "logged cause"), *FAULT_TABLE]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    terminalreporter.section("fault injection: time to the safe state")
    for r in rows:
        terminalreporter.write_line("  ".join(c.ljust(w) for c, w in zip(r[:3], widths)) + "  " + r[3])
