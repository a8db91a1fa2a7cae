"""Shared fixtures: the shipped config and scenarios, and a runner for the CLI as a user runs it."""

from __future__ import annotations

import contextlib
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from support import tiers

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
# The scenario names the package ships, from the folder itself (so a new scenario needs no test edit).
SHIPPED_SCENARIOS = sorted(p.stem for p in (CONFIGS / "scenarios").glob("*.yaml"))


# Hypothesis profiles: `ci` (every suite at the size it was built for: what scripts/test runs)
# and `fast` (a fifth of it, for the inner loop: scripts/test --fast). Both are derandomised
# (the same examples every run: a failure is reproducible, a pass is not luck) and keep no
# example database. A suite states its size as `examples(n)`, n examples under `ci`.
_PROFILE_SCALE = {"ci": 1.0, "fast": 0.2}
for _name in _PROFILE_SCALE:
    settings.register_profile(_name, max_examples=100, derandomize=True, database=None, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
_profile = ["ci"]


def examples(n: int) -> int:
    """The example count of a suite sized `n` under the `ci` profile, in the profile loaded."""
    return max(1, round(n * _PROFILE_SCALE[_profile[0]]))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--fast", action="store_true",
                     help="the in-process tier only (no process, realtime, slow or wheel tests), "
                          "the fast Hypothesis profile; a test that starts a process fails")


def pytest_configure(config: pytest.Config) -> None:
    for tier, what in (("process", "starts another process"), ("realtime", "runs on the wall clock"),
                       ("slow", f"over {tiers.SLOW_S:g} s on a quiet machine")):
        config.addinivalue_line("markers", f"{tier}: {what} (tests/support/tiers.py)")
    if config.getoption("fast"):
        _profile[0] = "fast"
        if not config.option.markexpr:
            config.option.markexpr = tiers.FAST_EXPRESSION
    settings.load_profile(_profile[0])


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    tiers.mark_items(items)


@pytest.fixture(autouse=True)
def _fast_tier_starts_no_process(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    if request.config.getoption("fast"):
        tiers.refuse_processes(monkeypatch, request.node.nodeid)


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


def daemon_config(tmp: Path, host_stall_ms: float = 1000.0, **safety: object) -> Path:
    """The shipped config as the service runs it on a rig, for daemon tests about something
    other than the loop's timing: the loop SCHED_FIFO (`daemon.sched_fifo_priority`; granted
    to root, else a warning and on), and by default a host that stalls for up to a second in
    the envelope (`envelope.host_stall_ms`: the overrun and stale checks ride through it), so
    that a shared host stalling the process (~20 ms now and then, over 100 ms loaded) does not
    fault the daemon mid-test (the checks have their own tests)."""
    import yaml

    from rtctl.core.schema import load_yaml

    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    data["daemon"] = dict(data["daemon"], sched_fifo_priority=50)
    data["envelope"] = dict(data["envelope"], host_stall_ms=host_stall_ms)
    data["safety"] = dict(data["safety"], **safety)
    path = tmp / "daemon.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def assert_daemon_ran(proc: subprocess.CompletedProcess) -> None:
    """A daemon run judged for something other than its timing ended as it should: exit 0, or
    exit 4 (stopped on a fault, README's exit codes) when the fault was an overrun burst, which
    a real-time loop on a shared machine may latch and which logs and writes all the same."""
    assert proc.returncode == 0 or (proc.returncode == 4 and "overrun burst" in proc.stderr), proc.stderr


def run_main(*args: str) -> subprocess.CompletedProcess:
    """`rtctl ARGS` in this process (the same code path as `run_cli`, without the start-up
    cost of a new interpreter): exit code, stdout and stderr."""
    import io

    from rtctl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(args))
        except SystemExit as exc:   # argparse's usage errors
            rc = exc.code if isinstance(exc.code, int) else 2
    return subprocess.CompletedProcess(list(args), rc, out.getvalue(), err.getvalue())


def run_captured(capsys, *argv: str) -> tuple[int, str, str]:
    """`rtctl ARGV` in this process with pytest's capsys: (exit code, stdout, stderr)."""
    from rtctl.cli import main

    try:
        rc = main(list(argv))
    except SystemExit as exc:   # argparse's usage errors
        rc = exc.code if isinstance(exc.code, int) else 2
    out, err = capsys.readouterr()
    return rc, out, err


# --- fault-injection suite (tests/test_faults_suite.py): a summary table at the end of the run ---
# Rows of (transport, fault, time to the safe state, logged cause), added by the suite's tests.
FAULT_TABLE: list[tuple[str, str, str, str]] = []


# --- hostile-input suite (tests/test_hostile_*.py): inputs tried and failures per target ---
HOSTILE_COUNTS: dict[str, list[int]] = {}


@contextlib.contextmanager
def hostile(target: str):
    """Count one hostile input tried against `target`, and a failure if the body raises."""
    counts = HOSTILE_COUNTS.setdefault(target, [0, 0])
    counts[0] += 1
    try:
        yield
    except BaseException:
        counts[1] += 1
        raise


HOSTILE_TIME_S = [0.0, 0]   # seconds spent in the hostile modules' tests (setup, call, teardown); tests


def pytest_runtest_logreport(report) -> None:
    if Path(report.fspath).name.startswith("test_hostile_"):
        HOSTILE_TIME_S[0] += report.duration
        HOSTILE_TIME_S[1] += report.when == "call"


def _hostile_summary(terminalreporter) -> None:
    if not HOSTILE_COUNTS:
        return
    terminalreporter.section("hostile input: inputs tried per target")
    terminalreporter.write_line(f"the hostile suite: {HOSTILE_TIME_S[1]} tests, {HOSTILE_TIME_S[0]:.0f} s of this run")
    width = max(len(t) for t in HOSTILE_COUNTS)
    for target, (tried, failed) in sorted(HOSTILE_COUNTS.items()):
        terminalreporter.write_line(f"{target.ljust(width)}  tried {tried:6d}  failures {failed}")
    total = sum(c[0] for c in HOSTILE_COUNTS.values())
    terminalreporter.write_line(f"{'total'.ljust(width)}  tried {total:6d}  failures "
                                f"{sum(c[1] for c in HOSTILE_COUNTS.values())}")


def pytest_terminal_summary(terminalreporter):
    _hostile_summary(terminalreporter)
    if not FAULT_TABLE:
        return
    rows = [("transport", "fault", "time to safe state", "logged cause"), *FAULT_TABLE]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    terminalreporter.section("fault injection: time to the safe state")
    for r in rows:
        terminalreporter.write_line("  ".join(c.ljust(w) for c, w in zip(r[:3], widths)) + "  " + r[3])


def write_recorder_csv(path, columns, rows) -> None:
    """A HIL recorder's rows as a CSV log in the log's engineering units (header, then rows)."""
    from rtctl.telemetry.records import csv_header, csv_scales, write_csv_rows

    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(csv_header(columns) + "\n")
        write_csv_rows(f, rows, csv_scales(columns))


def wait_daemon_running(sock, proc, timeout_s: float = 20.0, why=lambda: "the daemon exited") -> dict:
    """Poll `status` on `sock` until the daemon `proc` reports running; its status then."""
    import time

    from rtctl.daemon.control_socket import ControlSocketError, request

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, why()
        try:
            st = request(str(sock), {"cmd": "status"}, timeout_s=2.0)
            if st.get("state") == "running":
                return st
        except ControlSocketError:
            pass
        time.sleep(0.05)
    raise AssertionError("the daemon did not come up")


def build_controller(name: str, config, dt_s: float):
    """Controller `name` as a run builds it from `config`: its gains, the nominal model, the
    loop period `dt_s` and the current limit."""
    from rtctl.controllers import make_controller

    return make_controller(name, config.controllers, config.model, dt_s, config.limits.current_limit_a)
