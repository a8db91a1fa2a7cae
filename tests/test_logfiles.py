"""Logs a lab can keep: self-describing, one format for `hil` and `run`, never overwritten
silently, checked before the run, created 0640 and never through a symlink; daemon rotation."""

from __future__ import annotations

import hashlib
import os
import stat
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import CONFIGS, assert_daemon_ran, run_cli
from rtctl import __version__
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.telemetry.logfile import LOG_MODE, open_log, read_metadata
from rtctl.reference import RefSample
from rtctl.core.schema import ConfigError
from rtctl.runtime.supervisor import STATE_NAMES
from rtctl.telemetry.writer import TelemetryWriter, log_ring

READ = {"comment": "#"}   # the one documented pandas argument


def _one_line_exit_2(proc, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("logs")
    hil = run_cli("hil", "--controller", "smc-sdob", "--scenario", "step", "--duration-s", "1.0",
                  "--log", str(tmp / "hil.csv"))
    assert hil.returncode == 0, hil.stderr
    run = run_cli("run", "--duration-s", "1.0", "--socket", str(tmp / "ctl.sock"), "--log", str(tmp / "run.csv"),
                  timeout=60)
    assert_daemon_ran(run)   # the logs are judged here, not the timing
    return {"hil": tmp / "hil.csv", "run": tmp / "run.csv"}


def test_hil_and_run_logs_read_with_one_call_and_have_the_same_columns(logs):
    hil, run = pd.read_csv(logs["hil"], **READ), pd.read_csv(logs["run"], **READ)
    assert list(hil.columns) == list(run.columns)
    assert list(hil.columns[:13]) == ["t_s", "x_ref_mm", "v_ref_mm_s", "y_meas_mm", "x_true_mm", "force_n",
                                      "u_cmd_ma", "u_ma", "ctl_id", "state_id", "overruns", "latency_s",
                                      "compute_s"]
    assert len(hil) == 1001 and len(run) >= 100   # real time on a shared machine: cycles may be skipped
    assert (hil["ctl_id"] == CONTROLLER_NAMES.index("smc-sdob")).all()
    assert hil["d_hat_mm_s3"].notna().sum() >= 1000 and hil["pid_p"].isna().all()
    assert hil["state_id"].iloc[-1] == STATE_NAMES.index("stopping")
    # (the daemon may have latched an overrun burst on a loaded machine)
    assert STATE_NAMES[int(run["state_id"].iloc[-1])] in ("stopping", "fault")
    assert np.isfinite(run["latency_s"].iloc[:-1]).all()   # measured in the daemon, real time


def test_logs_carry_their_metadata(logs):
    testbed = CONFIGS / "testbed.yaml"
    digest = hashlib.sha256(testbed.read_bytes()).hexdigest()
    for command, path in logs.items():
        meta = read_metadata(path)
        assert meta["version"] == __version__ and meta["command"] == command
        assert Path(meta["config"]).resolve() == testbed.resolve() and meta["config_sha256"] == digest
        assert meta["rate_hz"] == "1000" and meta["read_with"] == 'pandas.read_csv(path, comment="#")'
        assert meta["ctl_id"] == "0=pid 1=smc-sob 2=smc-sdob"
        assert meta["state_id"] == " ".join(f"{i}={n}" for i, n in enumerate(STATE_NAMES))
        assert time.time() - time.mktime(time.strptime(meta["start_utc"][:19], "%Y-%m-%dT%H:%M:%S")) \
            + time.timezone < 600
    assert read_metadata(logs["hil"])["controller"] == "smc-sdob"
    assert read_metadata(logs["hil"])["scenario"].startswith("step (")
    assert read_metadata(logs["run"])["controller"] == "pid" and read_metadata(logs["run"])["driver"] == "loopback"


def test_logs_are_created_0640(logs):
    for path in logs.values():
        assert stat.S_IMODE(path.stat().st_mode) == LOG_MODE


def test_mode_holds_whatever_the_umask(tmp_path):
    old = os.umask(0)
    try:
        open_log(tmp_path / "a.csv").close()
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.csv").stat().st_mode) == 0o640


def test_an_existing_log_is_refused_then_replaced_with_overwrite(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text("precious\n")
    for args in (("hil", "--duration-s", "0.5"), ("run", "--duration-s", "0.5", "--socket", str(tmp_path / "s"))):
        proc = run_cli(*args, "--log", str(log))
        _one_line_exit_2(proc, str(log), "exists", "--overwrite")
        assert log.read_text() == "precious\n"
    proc = run_cli("hil", "--duration-s", "0.5", "--log", str(log), "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert read_metadata(log)["command"] == "hil" and len(pd.read_csv(log, **READ)) == 501


def _quick_refusal(*args: str, words: tuple[str, ...] = ()) -> None:
    """A bad output path is refused BEFORE the run: a 30 s real-time run would otherwise start."""
    t0 = time.monotonic()
    proc = run_cli(*args)
    elapsed = time.monotonic() - t0
    _one_line_exit_2(proc, *words)
    assert proc.stdout == "" and elapsed < 20.0, (elapsed, proc.stdout)


@pytest.mark.parametrize("option,path,words", [
    ("--log", "/nonexistent/x.csv", ("directory /nonexistent does not exist",)),
    ("--plot", "/nonexistent/x.png", ("directory /nonexistent does not exist",)),
    ("--log", "/dev/full", ("/dev/full", "not a regular file")),
])
def test_hil_output_paths_are_checked_before_the_run(option, path, words):
    _quick_refusal("hil", "--realtime", "--duration-s", "30", option, path, words=words)


def test_compare_out_in_proc_is_refused_before_the_runs():
    _quick_refusal("compare", "--scenario", "tracking", "--out", "/proc/x")


def test_run_log_on_dev_full_is_refused_before_the_run(tmp_path):
    sock = tmp_path / "s.sock"
    _quick_refusal("run", "--duration-s", "30", "--socket", str(sock), "--log", "/dev/full")
    assert not sock.exists()


@pytest.mark.parametrize("command", ["hil", "run"])
def test_a_symlinked_log_is_refused(tmp_path, command):
    target = tmp_path / "target.txt"
    target.write_text("keep\n")
    link = tmp_path / "log.csv"
    link.symlink_to(target)
    extra = ("--socket", str(tmp_path / "s")) if command == "run" else ()
    for overwrite in ((), ("--overwrite",)):
        proc = run_cli(command, "--duration-s", "0.5", *extra, "--log", str(link), *overwrite)
        _one_line_exit_2(proc, "symbolic link")
        assert target.read_text() == "keep\n"


def test_open_log_refuses_a_symlink_created_after_the_check(tmp_path, monkeypatch):
    """O_NOFOLLOW: even a link that appears between the check and the open is not followed."""
    import rtctl.telemetry.logfile as lf

    target, link = tmp_path / "t", tmp_path / "l.csv"
    target.write_text("keep\n")
    real = lf.check_output_path

    def racing(path, what, *, overwrite):
        p = real(path, what, overwrite=overwrite)
        link.symlink_to(target)
        return p
    monkeypatch.setattr(lf, "check_output_path", racing)
    with pytest.raises(ConfigError, match="cannot create"):
        lf.open_log(link, overwrite=True)
    assert target.read_text() == "keep\n"


def _fill(writer: TelemetryWriter, ring, n: int) -> None:
    ref = RefSample()
    for i in range(n):
        ring.record(i * 1e-3, ref, 0.01, 0.01, 0.0, 0.0, 0.0, 0, 2, 0, 1e-5, 1e-5, (1.0, 2.0, 3.0))
        if ring.available() >= writer.batch_rows:   # batches as the writer thread takes them
            writer._emit(ring.take(writer.batch_rows))


def test_daemon_log_rotates_by_size_and_keeps_the_newest_parts(tmp_path):
    ring = log_ring(1024)
    path = tmp_path / "run.csv"
    w = TelemetryWriter(ring, csv_path=path, metadata={"command": "run"}, rotate_bytes=20_000, keep_files=3)
    w.open()
    _fill(w, ring, 5000)
    w.stop()
    assert len(w.parts) >= 5
    kept = [Path(p) for p in w.parts if Path(p).exists()]
    assert [p.name for p in kept] == [Path(p).name for p in w.parts[-3:]]
    assert kept[-1].name == f"run.{len(w.parts) - 1:03d}.csv"
    frames = [pd.read_csv(p, **READ) for p in kept]
    assert all(list(f.columns) == list(frames[0].columns) for f in frames)
    batch_bytes = 64 * 250   # a part ends within one batch of the limit
    assert all(20_000 <= p.stat().st_size < 20_000 + batch_bytes for p in kept[:-1])
    meta = read_metadata(kept[-1])
    assert meta["command"] == "run" and meta["part"] == str(len(w.parts) - 1)
    # nothing lost in the parts kept: consecutive times across part boundaries
    t = np.concatenate([f["t_s"].to_numpy() for f in frames])
    assert np.allclose(np.diff(t), 1e-3) and t[-1] == pytest.approx(4.999)


def test_rotation_off_writes_one_file(tmp_path):
    ring = log_ring(1024)
    w = TelemetryWriter(ring, csv_path=tmp_path / "one.csv", rotate_bytes=0)
    w.open()
    _fill(w, ring, 3000)
    w.stop()
    assert w.parts == [str(tmp_path / "one.csv")] and len(pd.read_csv(tmp_path / "one.csv", **READ)) == 3000


def test_rotation_keys_are_validated(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"extends: {CONFIGS / 'testbed.yaml'}\ntelemetry: {{rotate_mb: -1}}\n")
    proc = run_cli("check-config", str(cfg))
    _one_line_exit_2(proc, "telemetry.rotate_mb")


def test_daemon_log_name_takes_the_utc_start_time(tmp_path):
    proc = run_cli("run", "--duration-s", "0.3", "--socket", str(tmp_path / "s"),
                   "--log", str(tmp_path / "run-%Y%m%dT%H%M%SZ.csv"), timeout=60)
    assert_daemon_ran(proc)
    (log,) = tmp_path.glob("run-*Z.csv")
    assert len(log.name) == len("run-20260101T000000Z.csv")
    assert read_metadata(log)["start_utc"].replace("-", "").replace(":", "")[:15] == log.name[4:19]
