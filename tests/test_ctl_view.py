"""A human view of a running daemon: `rtctl ctl status` is a table on a terminal (a real
pseudo-terminal here) and JSON with --json or into a pipe; `rtctl ctl watch` shows the live
values, redrawn on a terminal and one line a sample into a pipe, and ends with one line and
exit 3 when the daemon goes away. Each against a daemon process of its own."""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import time

from conftest import ROOT, daemon_config, run_cli
from support.daemon import ctl, wait_up


def _on_a_terminal(*args: str, timeout_s: float = 30.0) -> tuple[int, str]:
    """`rtctl ARGS` with stdout on a pseudo-terminal: exit code and what it wrote there."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", *args], cwd=ROOT, stdout=slave,
                            stderr=subprocess.PIPE, text=True)
    os.close(slave)
    chunks = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        ready, _, _ = select.select([master], [], [], 0.1)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:   # EIO: the child closed its end
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    rc = proc.wait(timeout_s)
    os.close(master)
    return rc, b"".join(chunks).decode()


def _daemon(tmp_path):
    sock = tmp_path / "c.sock"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp_path)),
                             "--socket", str(sock), "--initial-position-mm", "20", "--duration-s", "60"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    wait_up(sock, proc)
    return sock, proc


def test_status_is_a_table_on_a_terminal_and_json_otherwise_and_watch_shows_live_values(tmp_path):
    sock, proc = _daemon(tmp_path)
    try:
        rc, text = _on_a_terminal("ctl", "--socket", str(sock), "status")
        assert rc == 0, text
        lines = text.replace("\r", "").splitlines()
        labels = [ln.split()[0] for ln in lines if ln.strip()]
        for label in ("state", "loop", "position", "current", "fault", "fallback", "timing", "driver"):
            assert label in labels, text
        assert "running" in text and "controller pid" in text and " mm" in text
        rc, text = _on_a_terminal("ctl", "--socket", str(sock), "status", "--json")
        assert rc == 0 and json.loads(text)["state"] == "running"
        assert ctl(sock, "status")["position_mm"] > 19.0      # into a pipe: JSON, as before
        piped = run_cli("ctl", "--socket", str(sock), "watch", "--count", "3", "--interval-s", "0.1")
        assert piped.returncode == 0, piped.stderr
        rows = piped.stdout.splitlines()
        assert len(rows) == 3 and all("running pid x=" in r and "fault=none" in r for r in rows), rows
        rc, text = _on_a_terminal("ctl", "--socket", str(sock), "watch", "--count", "2", "--interval-s", "0.1")
        assert rc == 0 and text.count("\x1b[H\x1b[2J") == 2 and "position" in text
        ctl(sock, "stop")
        proc.wait(30)
        gone = run_cli("ctl", "--socket", str(sock), "watch", "--interval-s", "0.1")
        assert gone.returncode == 3 and gone.stderr.count("\n") == 1, gone.stderr
    finally:
        proc.kill()
        proc.wait()


def test_the_table_renders_a_faulted_status_without_gaps():
    """Every row of a reply with a fault, a fallback and a runaway names them (in process)."""
    from rtctl.commands.ctl_view import status_table, watch_line

    st = {"state": "fault", "controller": "pid", "controllers": ["pid", "smc-sdob"], "rate_hz": 1000.0,
          "t_s": 3.2, "cycles": 3200, "overruns": 4, "position_mm": 37.5, "reference_mm": 40.0,
          "reference": "hold", "current_ma": 0.0, "fault": "stale feedback: 12 cycles", "fault_code": "stale",
          "device_faults": ["watchdog"], "fallback": {"controller": "pid", "cause": "innovation", "cycle": 9},
          "runaway": {"controller": "smc-sdob", "cycle": 9, "cause": "innovation"},
          "latency_us": {"p50": 40.0, "p99": float("nan"), "max": 900.0}, "compute_us": {},
          "driver": {"name": "serial", "open": True}, "telemetry": {},
          "faults": [{"cycle": 3100, "t_s": 3.1, "cause": "stale feedback: 12 cycles"}]}
    table = status_table(st)
    assert "stale feedback" in table and "device: watchdog" in table and "pid since cycle 9" in table
    assert "p99 -" in table and "history" in table
    assert "fault=stale device=watchdog" in watch_line(st)
