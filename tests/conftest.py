"""Shared fixtures: the shipped config and scenarios, and a runner for the CLI as a user runs it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def testbed_config():
    from rtctl.config import load_config

    return load_config(CONFIGS / "testbed.yaml")


def run_cli(*args: str, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`python -m rtctl ARGS` in a subprocess, as a user would run it."""
    env = dict(os.environ)
    env.pop("RTCTL_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "rtctl", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or ROOT, env=env)
