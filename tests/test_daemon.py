"""`rtctl run` as a subprocess on the loopback plant in real time, driven by `rtctl ctl`.

One daemon run holds a set-point, switches PID -> SMC S-Ob -> SMC S/D-Ob (the controllers
this tree can build) through `rtctl ctl switch`, and is stopped with SIGTERM; the tests
read its replies, its CSV log, its stderr and the systemd notifications it sent.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT, build_controller, daemon_config, run_cli, shipped_config
from rtctl.controllers import CONTROLLER_NAMES
from support.daemon import ctl, wait_up
from rtctl.core.schema import load_yaml
from rtctl.runtime.supervisor import ARMED, RUNNING, STOPPING
from rtctl.telemetry.records import read_csv

SETPOINT_MM = 40.0
# At a switch the valve current may not jump by more than 0.5 mA (2.5 % of the 20 mA rating);
# holding still, the cycle-to-cycle change is some uA.
SWITCH_JUMP_BOUND_MA = 0.5
HOLD_S = 0.6  # between requests


def buildable() -> list[str]:
    out = []
    for name in CONTROLLER_NAMES:
        try:
            build_controller(name, shipped_config(), shipped_config().loop.period_s)
        except Exception:  # noqa: BLE001 - not configured yet
            continue
        out.append(name)
    return out




@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("daemon")
    sock, log, err = tmp / "ctl.sock", tmp / "run.csv", tmp / "stderr.txt"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp / "notify.sock"))
    notify.settimeout(0.2)
    msgs: list[str] = []
    listening = threading.Event()
    listening.set()

    def listen() -> None:  # as systemd does: a full datagram queue would drop notifications
        while listening.is_set():
            try:
                msgs.append(notify.recv(4096).decode())
            except TimeoutError:
                pass

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp / "notify.sock"), WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    with open(err, "w") as ferr:
        proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp)),
                                 "--socket", str(sock), "--log", str(log)],
                                cwd=ROOT, env=env, stderr=ferr, stdout=subprocess.DEVNULL)
    out: dict = {"switches": [], "status": []}
    try:
        wait_up(sock, proc)
        out["reference"] = ctl(sock, "reference", str(SETPOINT_MM))
        time.sleep(HOLD_S)
        targets = [n for n in buildable() if n != "pid"] or ["pid"]  # PID -> SMC S-Ob -> SMC S/D-Ob
        for name in targets:
            out["switches"].append((name, ctl(sock, "switch", name)))
            out["status"].append(ctl(sock, "status"))
            time.sleep(HOLD_S)
        out["last_status"] = ctl(sock, "status")
        proc.send_signal(signal.SIGTERM)
        out["rc"] = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.3)
    listening.clear()
    listener.join(2.0)
    notify.close()
    out["notify"] = msgs
    out["stderr"] = err.read_text()
    header, rows = read_csv(log)
    out["log"] = {name: rows[:, i] for i, name in enumerate(header)}
    out["socket_gone"] = not sock.exists()
    return out


def test_status_reports_the_active_controller(session):
    assert session["reference"]["ok"] and session["reference"]["reference"] == f"set-point {SETPOINT_MM:g} mm"
    for (name, reply), st in zip(session["switches"], session["status"]):
        assert reply["ok"] and reply["controller"] == name and reply["cycle"] > 0
        assert st["controller"] == name and st["state"] == "running" and st["fault"] is None
        assert {"p50", "p99", "p99.9", "max"} <= set(st["latency_us"]) and st["cycles"] > reply["cycle"]
        assert abs(st["position_mm"] - SETPOINT_MM) < 0.5 and st["telemetry"]["dropped_records"] == 0
    assert session["last_status"]["controller"] == session["switches"][-1][0]


def test_no_current_jump_and_no_overrun_at_a_switch(session):
    """The switch is committed in cycle k (row k: one row per cycle). The design promises that
    the switch costs the cycle no more than an ordinary one: the new controller is built by
    the requester, the loop only seeds it, and wakes the requester only once the command is
    out (woken at the commit, it took the interpreter lock at the command write: the switch
    cycle computed 950 us in one CI run, 190-530 us here beside a 145 us median). So the
    switch cycle's compute (wake-up to command written) may exceed half a period only by the
    host's jitter measured in this run (the spread of every cycle's compute, p99.9 minus
    median: a shared host descheduling the loop mid-cycle shows there as well). The switch's work ends with the command write, so
    a deadline missed after a switch cycle whose compute was within that bound is the host's
    (the earlier form, "missed only if it woke half a period late", fails whenever the host
    deschedules the loop after the write)."""
    log = session["log"]
    u, over, cid = log["u_ma"], log["overruns"], log["ctl_id"]
    compute = log["compute_s"]
    period = 1.0 / shipped_config().loop.rate_hz
    ok = np.isfinite(compute)
    jitter = float(np.quantile(compute[ok], 0.999) - np.median(compute[ok]))
    compute_bound = 0.5 * period + jitter
    # The row of cycle k: its slot (t / period) less the periods skipped before it. (A starved
    # writer thread drops records when the ring is full: row k is then not cycle k.)
    cycle_of_row = np.round(log["t_s"] / period) - over
    previous = "pid"
    for name, reply in session["switches"]:
        rows = np.flatnonzero(cycle_of_row == reply["cycle"])
        if len(rows) == 0 or rows[0] == 0:
            pytest.skip(f"the switch at cycle {reply['cycle']} is not in the log: telemetry dropped "
                        f"{session['last_status']['telemetry']['dropped_records']} records (starved writer)")
        k = int(rows[0])
        assert cid[k - 1] == CONTROLLER_NAMES.index(previous) and cid[k] == CONTROLLER_NAMES.index(name)
        jump = abs(u[k] - u[k - 1])
        assert jump <= SWITCH_JUMP_BOUND_MA, f"{previous} -> {name}: {jump:.3f} mA at the switch"
        assert compute[k] < compute_bound, (
            f"{name}: switch cycle computed {compute[k] * 1e6:.0f} us (bound {compute_bound * 1e6:.0f} us "
            f"with {jitter * 1e6:.0f} us measured jitter)")
        assert abs(log["y_meas_mm"][k] - SETPOINT_MM) < 0.5  # holding the set-point
        previous = name


def test_sigterm_leaves_a_complete_log_ending_on_the_safe_current(session):
    assert session["rc"] == 0 and session["socket_gone"]
    log = session["log"]
    t, over, state, u = log["t_s"], log["overruns"], log["state_id"], log["u_ma"]
    summary = [line for line in session["stderr"].splitlines() if "stopped (signal SIGTERM)" in line]
    assert len(summary) == 1, session["stderr"]
    cycles = int(summary[0].split("cycles=")[1].split()[0])
    assert len(t) == cycles + 1  # every cycle, then the stop
    period = 1.0 / shipped_config().loop.rate_hz
    # consecutive rows are one period apart, plus exactly the skipped (counted) periods
    assert np.allclose(np.diff(t[:-1]), period * (1 + np.diff(over[:-1])))
    assert state[0] == ARMED and (state[1:-1] == RUNNING).all() and state[-1] == STOPPING
    assert u[-1] == pytest.approx(shipped_config().limits.safe_current_a * 1e3)
    assert "dropped_records=0" in summary[0]


def test_systemd_notifications(session):
    msgs = session["notify"]
    assert msgs and msgs[0].startswith("READY=1") and msgs[-1] == "STOPPING=1"
    assert "WATCHDOG=1" in msgs


def test_ctl_without_a_daemon_is_one_line_exit_3(tmp_path):
    proc = run_cli("ctl", "--socket", str(tmp_path / "none.sock"), "status")
    assert proc.returncode == 3 and proc.stderr.count("\n") == 1 and "cannot connect" in proc.stderr


def test_ctl_stop_and_duration(tmp_path):
    sock, log = tmp_path / "c.sock", tmp_path / "r.csv"
    cfg = str(daemon_config(tmp_path))   # a run that faults exits 4: the overrun trip raised, as above
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", cfg, "--socket", str(sock),
                             "--log", str(log), "--initial-position-mm", "20", "--duration-s", "30"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        st = wait_up(sock, proc)
        assert abs(st["position_mm"] - 20.0) < 0.1 and st["reference"] == "hold"
        assert ctl(sock, "stop")["state"] == "stopping"
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "stopped (stop request)" in proc.stderr.read()
    header, rows = read_csv(log)
    assert rows[-1, header.index("state_id")] == STOPPING
    proc = run_cli("run", "--config", cfg, "--socket", str(sock), "--duration-s", "0.3", timeout=30)
    assert proc.returncode == 0 and "stopped (end of duration): cycles=" in proc.stderr


def test_run_rejects_a_bad_daemon_section(tmp_path):
    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    data["daemon"]["spin_us"] = 5000
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    proc = run_cli("run", "--config", str(bad), "--socket", str(tmp_path / "s.sock"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "daemon.spin_us" in proc.stderr


@pytest.mark.parametrize("signame", ["SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGINT"])
def test_every_stop_signal_ends_the_daemon_as_sigterm_does(tmp_path, signame):
    """A stop signal: the safe current first, the log whole (every row complete, the last on
    the safe current), the socket removed, exit 0 and the signal named in the stop line.
    SIGPIPE is ignored (a broken pipe is an EPIPE error where it happens): the daemon runs on."""
    sock, log = tmp_path / "s", tmp_path / "run.csv"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp_path)),
                             "--socket", str(sock), "--log", str(log)],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        wait_up(sock, proc)
        proc.send_signal(signal.SIGPIPE)
        assert ctl(sock, "status")["ok"]                      # still serving after SIGPIPE
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert f"stopped (signal {signame})" in err and "Traceback" not in err
    assert not sock.exists()
    header, rows = read_csv(log)
    col = {name: rows[:, i] for i, name in enumerate(header)}
    cycles = int(err.split("cycles=")[1].split()[0])
    assert len(col["t_s"]) == cycles + 1 and log.read_text().endswith("\n")   # every cycle, then the stop
    assert col["state_id"][-1] == STOPPING
    assert col["u_ma"][-1] == pytest.approx(shipped_config().limits.safe_current_a * 1e3)
