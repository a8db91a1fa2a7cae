"""The daemon's log under attack: a second writer, a rotation target in the way, the log's
directory removed mid-run, a full filesystem, an empty `--log`, an unresolvable UDP host.

Regression tests of issue 22, rows 1 (a second daemon with `--overwrite` truncated a live
log), 2 (a vanished directory or a part in the way stopped the writer with exit 0 and
`dropped_records=0`), 3 (ENOSPC: exit 1 "internal error", the last row cut), 4 (`--log ""`
ran with no log) and 9 (an unresolvable `telemetry.udp.host` looked up at every datagram).
Every daemon here runs for real, in its own process, on the loopback plant.

The full filesystem is a real one: a 256 KiB tmpfs mounted in a private mount namespace
(`unshare -Urm`, no root needed where unprivileged user namespaces are allowed). Where they
are not, the same run is made under RLIMIT_FSIZE, whose EFBIG takes the same path (a write
that fails part-way) - the test says which it used.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from conftest import ROOT, daemon_config, hostile, run_cli, wait_daemon_running
from rtctl.core.exit_codes import EXIT_CONFIG, EXIT_LOG

READ = {"comment": "#"}
STOPPED = re.compile(r"stopped \(.*\): cycles=(\d+) overruns=\d+ .* log_rows=(\d+) dropped_records=(\d+)")


def variant(tmp: Path, name: str = "v.yaml", **sections: dict) -> Path:
    """The daemon test config with `sections` merged over it (`extends:`)."""
    path = tmp / name
    path.write_text(yaml.safe_dump({"extends": str(daemon_config(tmp)), **sections}))
    return path


def stopped_counts(stderr: str) -> tuple[int, int, int]:
    """(cycles, log_rows, dropped_records) of the daemon's "stopped" line."""
    m = STOPPED.search(stderr)
    assert m, stderr
    return int(m[1]), int(m[2]), int(m[3])


def one_line(proc: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: "), proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_a_second_daemon_cannot_overwrite_a_live_log(tmp_path):
    """Row 1: another socket, `--overwrite`, the first daemon's live log: refused (the log is
    locked while written), and the first daemon's log reads whole."""
    log = tmp_path / "run.csv"
    cfg = daemon_config(tmp_path)
    first = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--socket",
                              str(tmp_path / "a.sock"), "--log", str(log)], cwd=ROOT,
                             stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        wait_daemon_running(tmp_path / "a.sock", first, 30.0)
        with hostile("log: a second writer"):
            second = run_cli("run", "--config", str(cfg), "--socket", str(tmp_path / "b.sock"), "--log", str(log),
                             "--overwrite", "--duration-s", "1", timeout=60)
            one_line(second, EXIT_CONFIG, "another process is writing it")
        first.terminate()
        _, err = first.communicate(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0, err
    assert b"\0" not in log.read_bytes()
    _, rows, dropped = stopped_counts(err)
    assert len(pd.read_csv(log, **READ)) == rows and dropped == 0


def test_a_part_of_an_earlier_run_in_the_way_of_rotation_is_refused_before_the_run(tmp_path):
    """Row 2, the rotation target: found at start (exit 2, one line), not at the first rotation."""
    old = tmp_path / "run.001.csv"
    old.write_text("an earlier run's part\n")
    cfg = variant(tmp_path, telemetry={"rotate_mb": 0.02})
    with hostile("log: rotation target in the way"):
        proc = run_cli("run", "--config", str(cfg), "--socket", str(tmp_path / "s"), "--log",
                       str(tmp_path / "run.csv"), "--duration-s", "2", timeout=60)
        one_line(proc, EXIT_CONFIG, "run.001.csv", "in the way")
    assert old.read_text() == "an earlier run's part\n" and not (tmp_path / "run.csv").exists()


def test_the_log_directory_removed_mid_run_is_exit_5_with_a_true_count(tmp_path):
    """Row 2, the vanished directory: the next rotation fails; the run goes on (the valve is
    controlled), every later cycle is counted as not logged, exit 5 (EXIT_LOG)."""
    logs = tmp_path / "logs"
    logs.mkdir()
    cfg = variant(tmp_path, telemetry={"rotate_mb": 0.02})   # a part every ~0.1 s at 1 kHz
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--socket",
                             str(tmp_path / "s"), "--log", str(logs / "run.csv"), "--duration-s", "3"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    with hostile("log: directory removed mid-run"):
        wait_daemon_running(tmp_path / "s", proc, 30.0)
        shutil.rmtree(logs)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == EXIT_LOG, err
        cycles, rows, dropped = stopped_counts(err)
        assert dropped > 0 and rows + dropped == cycles + 1, (cycles, rows, dropped)   # + the stop's record
        assert "cannot rotate" in err and "Traceback" not in err


def _full_fs_run(tmp: Path, cfg: Path) -> tuple[subprocess.CompletedProcess, Path, str]:
    """A 3 s run logging onto a filesystem that fills up; (the run, the log as left, how)."""
    out = tmp / "left.csv"
    run = [sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--socket", str(tmp / "s"),
           "--duration-s", "3"]
    probe = subprocess.run(["unshare", "-Urm", "true"], capture_output=True) if shutil.which("unshare") else None
    if probe is not None and probe.returncode == 0:
        mnt = tmp / "mnt"
        mnt.mkdir()
        # the log lives only in this mount namespace: copied out before the namespace ends
        script = (f'mount -t tmpfs -o size=256k rtctl-full "{mnt}" || exit 99\n'
                  f'"$@" --log "{mnt}/run.csv"; rc=$?\ncp "{mnt}/run.csv" "{out}"\nexit $rc\n')
        proc = subprocess.run(["unshare", "-Urm", "sh", "-c", script, "sh", *run], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        if proc.returncode != 99:
            return proc, out, "a 256 KiB tmpfs (ENOSPC)"
    limit = ("import resource, os, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (256 << 10, 256 << 10)); "
             "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])")
    proc = subprocess.run([sys.executable, "-c", limit, *run[1:], "--log", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    return proc, out, "RLIMIT_FSIZE 256 KiB (EFBIG)"


def test_a_full_filesystem_keeps_every_row_before_the_error_whole_and_exits_5(tmp_path):
    """Row 3: the write that fails is cut back to the last whole row; exit 5 with the
    "stopped" line; the rows in the file are the `log_rows` it reports."""
    with hostile("log: full filesystem"):
        proc, left, how = _full_fs_run(tmp_path, daemon_config(tmp_path))
        print(f"full filesystem: {how}")
        assert proc.returncode == EXIT_LOG, (how, proc.returncode, proc.stderr[-2000:])
        cycles, rows, dropped = stopped_counts(proc.stderr)
        assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
        text = left.read_text()
        assert text.endswith("\n")
        table = pd.read_csv(left, **READ)
        assert len(table) == rows > 0 and rows + dropped == cycles + 1, (how, rows, dropped, cycles)
        lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
        assert all(ln.count(",") == lines[0].count(",") for ln in lines)   # every row whole
        assert not table["t_s"].isna().any()


def test_an_empty_log_path_is_refused(tmp_path):
    """Row 4: `--log ""` and `telemetry.log_path: ""` are mistakes (exit 2), not "no log"."""
    for args in (("--log", ""), ("--config", str(variant(tmp_path, telemetry={"log_path": ""})))):
        with hostile("log: empty path"):
            proc = run_cli("run", "--socket", str(tmp_path / "s"), "--duration-s", "1", *args, timeout=60)
            one_line(proc, EXIT_CONFIG)
            assert "not a file name" in proc.stderr or "log_path" in proc.stderr


def test_an_unresolvable_udp_host_is_refused_at_start_and_a_name_is_looked_up_once(tmp_path):
    """Row 9: the host is resolved once before the run (at most RESOLVE_TIMEOUT_S); a name
    that does not resolve is exit 2; a name that does is sent to as its address, so the
    writer never waits on a lookup: every row of the run is logged."""
    from rtctl.telemetry.udp import RESOLVE_TIMEOUT_S

    bad = variant(tmp_path, "bad.yaml", telemetry={"udp": {"enabled": True, "host": "rtctl-none.invalid",
                                                           "rate_hz": 1000.0}})
    with hostile("telemetry: unresolvable UDP host"):
        t0 = time.monotonic()
        proc = run_cli("run", "--config", str(bad), "--socket", str(tmp_path / "s"), "--duration-s", "3",
                       "--log", str(tmp_path / "bad.csv"), timeout=60)
        one_line(proc, EXIT_CONFIG, "rtctl-none.invalid")
        # start-up (imports, the controllers' kernels) plus the lookup's bound: never the 3 s run
        assert time.monotonic() - t0 < 30.0 + RESOLVE_TIMEOUT_S
        assert not (tmp_path / "bad.csv").exists()
    good = variant(tmp_path, "good.yaml", telemetry={"udp": {"enabled": True, "host": "localhost",
                                                             "rate_hz": 1000.0}})
    proc = run_cli("run", "--config", str(good), "--socket", str(tmp_path / "s2"), "--duration-s", "2",
                   "--log", str(tmp_path / "good.csv"), timeout=60)
    assert proc.returncode in (0, 4), proc.stderr
    cycles, rows, dropped = stopped_counts(proc.stderr)
    assert rows == cycles + 1 and dropped == 0   # every cycle and the stop's record
