"""The shipped systemd unit: hardened (systemd-analyze security), valid (systemd-analyze verify),
on a hardware config shipped in the package; and the STATUS= lines the daemon sends."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import sys

import pytest

from conftest import CONFIGS, ROOT, daemon_config
from rtctl.config import load_config
from rtctl.runtime.sdnotify import Notifier, status_for_event

UNIT = CONFIGS / "rtctl.service"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed on this machine")
MAX_EXPOSURE = 4.0


def _directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if line and not line.startswith(("#", "[")) and "=" in line:
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_runs_a_hardware_config_as_a_dedicated_user_with_two_capabilities():
    d = _directives()
    assert d["User"] == ["rtctl"] and d["NoNewPrivileges"] == ["yes"]
    assert d["CapabilityBoundingSet"] == ["CAP_SYS_NICE CAP_IPC_LOCK"] == d["AmbientCapabilities"]
    for key, value in (("ProtectSystem", "strict"), ("ProtectHome", "yes"), ("PrivateTmp", "yes"),
                       ("DevicePolicy", "closed"), ("RestrictAddressFamilies", "AF_UNIX AF_CAN")):
        assert d[key] == [value], key
    assert d["DeviceAllow"] == ["/dev/ttyUSB0 rw"]
    exec_start = d["ExecStart"][0].split()
    config = exec_start[exec_start.index("--config") + 1]
    cfg = load_config(config)   # a shipped name, resolved from the package as the daemon would
    assert cfg.driver.name in ("serial", "can")
    assert cfg.driver.options.get("port") == "/dev/ttyUSB0"   # the one device the unit allows
    assert "%%Y" in d["ExecStart"][0]                           # one log per start, never overwritten


@needs_analyze
def test_systemd_analyze_security_rates_the_unit_ok():
    proc = subprocess.run([ANALYZE, "security", "--offline=true", str(UNIT)], capture_output=True, text=True,
                          timeout=120)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", proc.stdout)
    assert m, proc.stdout[-2000:] + proc.stderr
    assert float(m.group(1)) <= MAX_EXPOSURE, proc.stdout[-3000:]


@needs_analyze
def test_systemd_analyze_verify_passes_with_an_existing_exec_start(tmp_path):
    exe = tmp_path / "rtctl"
    exe.write_text("#!/bin/sh\nexit 0\n")
    exe.chmod(0o755)
    text = re.sub(r"^ExecStart=\S+", f"ExecStart={exe}", UNIT.read_text(), flags=re.M)
    unit = tmp_path / "rtctl.service"
    unit.write_text(text)
    proc = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=120)
    problems = [line for line in (proc.stdout + proc.stderr).splitlines() if "rtctl.service" in line]
    assert proc.returncode == 0 and not problems, proc.stdout + proc.stderr


@pytest.mark.parametrize("kind,message,expected", [
    ("arm", "pid", "armed: pid"),
    ("fault", "stale feedback: seq 12 repeated 5 times", "faulted: stale feedback: seq 12 repeated 5 times"),
    ("fallback", "smc-sdob -> pid: non-finite output", "fallback active: smc-sdob -> pid"),
    ("reset", "fault cleared by request", "armed: fault cleared"),
    ("switch", "pid -> smc-sob", "running smc-sob"),
    ("stop", "", "stopping"),
])
def test_status_line_for_each_state_change(kind, message, expected):
    controller = "smc-sob" if kind == "switch" else "pid"
    assert status_for_event(kind, message, controller).startswith(expected)


def test_daemon_sends_status_on_each_state_change(tmp_path):
    """A daemon run under a fake $NOTIFY_SOCKET; a switch to a controller and a fault request
    show up as STATUS= lines between READY=1 and STOPPING=1."""
    import os
    import threading
    import time

    from conftest import run_cli

    sock_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(sock_path))
    notify.settimeout(0.2)
    msgs: list[str] = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            try:
                msgs.append(notify.recv(4096).decode())
            except TimeoutError:
                pass
    th = threading.Thread(target=listen, daemon=True)
    th.start()
    ctl_sock = tmp_path / "ctl.sock"
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path))
    # the daemon as the service runs it, SCHED_FIFO (conftest.daemon_config): this test is about
    # the STATUS= lines, not about a stalled shared host (the overrun trip has its own tests)
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp_path)),
                             "--duration-s", "6", "--socket", str(ctl_sock)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 20
        while not any(m.startswith("READY=1") for m in msgs) and time.monotonic() < end:
            time.sleep(0.05)
        assert run_cli("ctl", "--socket", str(ctl_sock), "switch", "smc-sob").returncode == 0
        assert run_cli("ctl", "--socket", str(ctl_sock), "stop").returncode == 0
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        time.sleep(0.3)
        done.set()
        th.join(2)
        notify.close()
    status = [m for m in msgs if m.startswith("STATUS=")]
    assert msgs[0].startswith("READY=1\nSTATUS=running pid"), msgs[:3]
    assert any(s.startswith("STATUS=running smc-sob") for s in status), status
    assert status[-1].startswith("STATUS=stopping") and msgs[-1] == "STOPPING=1", msgs[-3:]


def test_notifier_sends_status(tmp_path):
    path = tmp_path / "n.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(path))
    n = Notifier({"NOTIFY_SOCKET": str(path)})
    assert n.status("faulted: x")
    assert srv.recv(100) == b"STATUS=faulted: x"
    n.close()
    srv.close()


def _daemon_notifying(tmp_path):
    """An unstarted daemon (shipped config) whose notifier sends to a socket read here."""
    from conftest import shipped_config
    from rtctl.daemon.parts import RunOptions
    from rtctl.daemon.service import Daemon

    path = tmp_path / "n.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(path))
    srv.settimeout(2.0)
    d = Daemon(shipped_config(), RunOptions(serve=False))
    d.notifier = Notifier({"NOTIFY_SOCKET": str(path)})
    return d, srv


def test_daemon_forwards_fault_and_fallback_events_as_status(tmp_path):
    from rtctl.runtime.supervisor import Event

    d, srv = _daemon_notifying(tmp_path)
    d.house.ready_sent = True
    d.supervisor.events.put(Event(1.0, 1000, "fault", "feedback: stale: seq 7 repeated 5 times"))
    d.supervisor.events.put(Event(2.0, 2000, "fallback", "controller smc-sdob raised ValueError; replaced by pid"))
    d.house.drain_events()
    got = [srv.recv(4096).decode(), srv.recv(4096).decode()]
    assert got[0] == ("STATUS=faulted: feedback: stale: seq 7 repeated 5 times; valve at the safe current "
                      "until `rtctl ctl reset`")
    assert got[1] == "STATUS=fallback active: controller smc-sdob raised ValueError; replaced by pid"
    d.notifier.close()
    srv.close()


def test_a_fault_before_ready_is_what_ready_says(tmp_path):
    """A fault latched in the first cycles (an overrun burst at start-up): READY=1 carries
    "faulted: ...", with no STATUS= before it, so `systemctl status` never shows "running"
    over a latched fault."""
    from rtctl.core.fault import OVERRUN, Cause

    d, srv = _daemon_notifying(tmp_path)
    d.supervisor.latch(Cause(OVERRUN, "overrun burst: 5 periods missed (limit 5)"), 39, 0.039)
    d.loop.result.cycles = 40
    d.house._show_fault()
    d.house._watchdog(0.25)
    first = srv.recv(4096).decode()
    assert first == "READY=1\nSTATUS=faulted: overrun: overrun burst: 5 periods missed (limit 5)", first
    d.notifier.close()
    srv.close()
