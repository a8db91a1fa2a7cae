"""Daemon parts without a subprocess: config section, sd_notify, watchdog health, OS settings, bench parser."""

from __future__ import annotations

import gc
import os
import socket
import threading
import time

import pytest

from conftest import CONFIGS, shipped_config
from rtctl.runtime import rt_os
from benchmarks.latency import parse_cyclictest
from rtctl.config import parse_config
from rtctl.daemon.parts import RunOptions
from rtctl.daemon.service import Daemon
from rtctl.daemon.housekeeping import loop_healthy
from rtctl.core.schema import ConfigError, load_yaml
from rtctl.runtime.sdnotify import Notifier


def _with_daemon(**daemon) -> object:
    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    data["daemon"] = {**data.get("daemon", {}), **daemon}
    return parse_config(data, "t.yaml")


def test_daemon_section_of_the_shipped_config():
    d = shipped_config().daemon
    assert d.controller == "pid" and d.fallback_controller == "pid" and d.socket_path.endswith(".sock")
    assert 0.0 < d.spin_s < shipped_config().loop.period_s and d.rt.gc_freeze


@pytest.mark.parametrize("key, value, words", [
    ("controller", "lqr", "daemon.controller: must be one of"),
    ("fallback_controller", "lqr", "daemon.fallback_controller: must be one of"),
    ("spin_us", 1000, "daemon.spin_us: must be shorter than the loop period"),
    ("sched_fifo_priority", 100, "daemon.sched_fifo_priority: must be <= 99"),
    ("cpu_affinity", [0, -1], "daemon.cpu_affinity: must be a list of CPU numbers"),
    ("loopback_initial_position_mm", 80, "daemon.loopback_initial_position_mm: must be <= 75"),
    ("spin", 1, "daemon.spin: unknown key"),
])
def test_daemon_section_errors_are_one_line(key, value, words):
    with pytest.raises(ConfigError) as e:
        _with_daemon(**{key: value})
    assert words in str(e.value) and "\n" not in str(e.value) and str(e.value).startswith("t.yaml: ")


def test_fallback_none_and_initial_position():
    d = _with_daemon(fallback_controller="none", loopback_initial_position_mm=10).daemon
    assert d.fallback_controller is None and d.loopback_initial_position_m == pytest.approx(0.01)


def test_the_daemon_builds_the_loopback_through_the_registry():
    """The run's world (plant, encoder, period, start, safe current) and the driver: section's
    options reach the loopback as they reach any backend; a start outside the stroke is the
    user's mistake."""
    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    data["driver"] = {"type": "loopback", "watchdog_s": 0.25}
    cfg = parse_config(data, "t.yaml")
    drv = Daemon(cfg, RunOptions(serve=False, initial_position_m=0.02)).driver
    assert (drv.name, drv.watchdog_s, drv.x0_m, drv.period_s) == ("loopback", 0.25, 0.02, cfg.loop.period_s)
    assert drv.params is cfg.plant and drv.device.safe_current_a == cfg.limits.safe_current_a
    drv = Daemon(shipped_config(), RunOptions(serve=False)).driver
    assert drv.x0_m == shipped_config().daemon.loopback_initial_position_m
    with pytest.raises(ConfigError, match="initial position 80 mm is outside the stroke 0..75 mm"):
        Daemon(shipped_config(), RunOptions(serve=False, initial_position_m=0.08))


def test_notifier_sends_datagrams_and_is_a_noop_outside_systemd(tmp_path):
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(tmp_path / "n.sock"))
    rx.settimeout(1.0)
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "n.sock"), "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_enabled and n.watchdog_interval_s == pytest.approx(2.0)
    assert n.ready("up") and n.watchdog() and n.stopping()
    assert [rx.recv(100) for _ in range(3)] == [b"READY=1\nSTATUS=up", b"WATCHDOG=1", b"STOPPING=1"]
    rx.close()
    assert not n.watchdog() and n.errors == 1  # nobody listens any more: counted, not raised
    n.close()
    off = Notifier({})
    assert not off.enabled and not off.ready() and not off.watchdog_enabled
    other = Notifier({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.address == "\0x" and not other.watchdog_enabled  # the watchdog is another process's


def test_loop_health_rule():
    assert loop_healthy(250, 0, 0.1) and loop_healthy(225, 25, 0.1)
    assert not loop_healthy(0, 0, 0.1)          # stalled
    assert not loop_healthy(200, 50, 0.1)       # 20 % of the deadlines missed


class FakeNotifier:
    watchdog_enabled = True
    watchdog_interval_s = 0.02

    def __init__(self) -> None:
        self.sent: list[str] = []

    def ready(self, status: str = "") -> bool:
        self.sent.append("READY")
        return True

    def watchdog(self) -> bool:
        self.sent.append("WATCHDOG")
        return True


def test_no_watchdog_ping_while_the_loop_is_stalled_or_overrunning():
    d = Daemon(shipped_config(), RunOptions(serve=False))
    d.notifier = FakeNotifier()
    res = d.loop.result
    d.loop.running = True
    house = threading.Thread(target=d.house.run, daemon=True)
    house.start()
    try:
        res.cycles = 5
        time.sleep(0.1)
        assert d.notifier.sent[:2] == ["READY", "WATCHDOG"]
        n = len(d.notifier.sent)
        time.sleep(0.1)                          # stalled: no cycles
        assert len(d.notifier.sent) == n
        for _ in range(10):                      # cycling but missing half the deadlines
            res.cycles += 5
            res.overruns += 5
            time.sleep(0.01)
        assert d.notifier.sent.count("WATCHDOG") == n - 1
        for _ in range(10):                      # healthy again
            res.cycles += 10
            time.sleep(0.01)
        assert d.notifier.sent.count("WATCHDOG") > n - 1
    finally:
        d.loop.running = False
        d.house.stop_event.set()
        house.join(1.0)


class DeniedOs:
    """An os module that refuses every real-time request, as for an unprivileged user."""

    SCHED_FIFO = os.SCHED_FIFO if hasattr(os, "SCHED_FIFO") else 1

    def sched_getscheduler(self, pid):
        return 0

    def sched_getparam(self, pid):
        return None

    def sched_param(self, prio):
        return prio

    def sched_setscheduler(self, pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    def sched_getaffinity(self, pid):
        return {0}

    def sched_setaffinity(self, pid, cpus):
        raise OSError(22, "Invalid argument")

    O_WRONLY = os.O_WRONLY

    def open(self, path, flags):
        raise PermissionError(13, "Permission denied")


class DeniedLibc:
    def mlockall(self, flags):
        import ctypes
        ctypes.set_errno(12)
        return -1


def test_each_failed_os_setting_says_so_once_and_the_rest_applies(caplog):
    settings = rt_os.RtSettings(sched_fifo_priority=50, cpu_affinity=(3,), mlockall=True, cpu_dma_latency_us=0,
                                gc_freeze=True)
    was = gc.isenabled()
    with caplog.at_level("WARNING", logger="rtctl.rt"):
        st = rt_os.apply(settings, osmod=DeniedOs(), libc=DeniedLibc())
    try:
        assert len(st.failed) == 4 and len(caplog.records) == 4
        assert "SCHED_FIFO" in st.failed[0] and "affinity" in st.failed[1] and "mlockall" in st.failed[2]
        assert "cpu_dma_latency" in st.failed[3]
        assert all("carrying on" in m for m in st.failed)
        assert st.applied == ["gc frozen and off"] and not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        rt_os.restore(st, osmod=DeniedOs(), libc=DeniedLibc())
    assert gc.isenabled() == was and gc.get_freeze_count() == 0


def test_default_settings_touch_nothing_but_the_collector():
    st = rt_os.apply(rt_os.RtSettings(gc_freeze=False))
    assert st.applied == [] and st.failed == []


def _policy_of_a_thread_started_in(context) -> tuple[int, int]:
    seen: list[tuple[int, int]] = []

    def look() -> None:
        seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    with context:
        th = threading.Thread(target=look)
        th.start()
    th.join()
    return seen[0]


def test_helper_threads_inherit_fifo_one_below_the_loop():
    """The daemon's helpers share the interpreter lock with its SCHED_FIFO loop: they start
    SCHED_FIFO one below it (rt_os.helper_threads), so an ordinary process cannot preempt one
    holding the lock; the starting thread's policy is restored after; priority 0 changes nothing."""
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, *before[:1], os.sched_param(before[1]))
    except PermissionError:
        pytest.skip("this process may not use SCHED_FIFO (no CAP_SYS_NICE): nothing to inherit")
    settings = rt_os.RtSettings(sched_fifo_priority=50, gc_freeze=False)
    assert _policy_of_a_thread_started_in(rt_os.helper_threads(settings)) == (os.SCHED_FIFO, 49)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    off = rt_os.RtSettings(sched_fifo_priority=0, gc_freeze=False)
    assert _policy_of_a_thread_started_in(rt_os.helper_threads(off)) == before
    assert rt_os.helper_priority(rt_os.RtSettings(sched_fifo_priority=1)) == 1


CYCLICTEST_OUT = """# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000000
000002 000090
000003 000009
000004 000000
# Total: 000000100
# Min Latencies: 00002
# Avg Latencies: 00002
# Max Latencies: 00950
# Histogram Overflows: 00001
# Histogram Overflow at cycle number:
# Thread 0: 00042
"""


def test_cyclictest_histogram_parser():
    r = parse_cyclictest(CYCLICTEST_OUT)
    assert r["count"] == 100 and r["overflows"] == 1 and r["max"] == 950.0
    assert r["p50"] == 2.0 and r["p99"] == 3.0 and r["p99.9"] == 950.0  # the overflow is the max
    with pytest.raises(ValueError):
        parse_cyclictest("# nothing\n")
