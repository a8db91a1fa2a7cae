"""Driving a daemon that runs in a process of its own, as a user does: `rtctl ctl` requests and
waiting for it to run."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from conftest import run_cli, wait_daemon_running


def ctl(sock: Path, *args: str) -> dict:
    proc = run_cli("ctl", "--socket", str(sock), *args, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def wait_up(sock: Path, proc: subprocess.Popen, timeout_s: float = 20.0) -> dict:
    return wait_daemon_running(sock, proc, timeout_s)
