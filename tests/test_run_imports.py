"""`rtctl run` on the rig's drivers imports nothing of the simulated world (docs/architecture.md).

The daemon runs for real, as a user starts it, against the virtual DSP in another process
on a pty: over serial, and over CAN through an slcan adapter on a pty (python-can's
`virtual` bus does not cross processes). The interpreter is wrapped only to write its
`sys.modules` to a file when `rtctl` exits; `-X importtime` adds, for a failure, the chain
of imports that pulled a module in. A run counts only if it did its work: exit 0, the DSP
saw the daemon enable and, at the end, disable the valve, and the log's measured position
is the DSP's piston (30 mm, where the loopback plant would start at mid-stroke). A loopback
run must import `rtctl.hil`: the check can see it.

These runs check imports, not timing: a loaded 2-core machine misses deadlines, so the
config raises the stale, overrun and heartbeat trips and the DSP's watchdog beyond the
run's length (the trips have their own tests, tests/test_faults_suite.py).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from conftest import CONFIGS, ROOT
from support.dsp import DspProcess

DURATION_S = 0.5
X0_MM = 30.0                 # the DSP's piston; the loopback plant starts at mid-stroke (37.5 mm)
# Until the daemon's first cycle the piston drifts on the valve's null bias (0.2-0.3 mm in the
# few seconds of start-up measured here): a few mm tell the DSP's piston from mid-stroke.
X0_TOLERANCE_MM = 3.0
DSP_WATCHDOG_MS = 5000.0     # beyond the run: a stalled host must not trip the device
SIMULATED_WORLD = "rtctl.hil"
# Writes sys.modules (sorted) to argv[1] when rtctl exits, however it exits; then `rtctl ARGS`.
WRAPPER = """\
import json, runpy, sys
out = sys.argv.pop(1)
sys.argv[0] = "rtctl"
try:
    runpy.run_module("rtctl", run_name="__main__", alter_sys=True)
finally:
    with open(out, "w") as f:
        json.dump(sorted(sys.modules), f)
"""
IMPORTTIME = re.compile(r"^import time:\s+\d+ \|\s+\d+ \|( *)(\S+)$")


def relaxed_config(tmp: Path, shipped: str, driver: str = "") -> Path:
    """A shipped config with the timing trips beyond the run (module doc)."""
    path = tmp / f"relaxed-{shipped}"
    path.write_text(f"extends: {(CONFIGS / shipped).resolve()}\n"
                    "envelope: {host_stall_ms: 60000}\nsafety: {heartbeat_timeout_ms: 60000}\n"
                    + driver)
    return path


def in_world(name: str) -> bool:
    return name == SIMULATED_WORLD or name.startswith(SIMULATED_WORLD + ".")


def import_chains(stderr: str) -> dict[str, list[str]]:
    """Each module `-X importtime` logged -> the modules whose import pulled it in, innermost first.
    importtime prints a module after what it imports, one level less indented."""
    lines = [(len(m[1]) // 2, m[2]) for m in map(IMPORTTIME.match, stderr.splitlines()) if m]
    chains: dict[str, list[str]] = {}
    for i, (depth, name) in enumerate(lines):
        chain, level = [], depth
        for later_depth, later in lines[i + 1:]:
            if later_depth < level:
                chain.append(later)
                level = later_depth
            if level == 0:
                break
        chains.setdefault(name, chain)
    return chains


def rtctl_run(tmp: Path, *args: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    """`rtctl run ARGS --duration-s --socket --log` in a new interpreter; the run and its sys.modules."""
    modules = tmp / "sys_modules.json"
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", WRAPPER, str(modules), "run", *args,
                           "--duration-s", str(DURATION_S), "--socket", str(tmp / "ctl.sock"),
                           "--log", str(tmp / "run.csv"), "--overwrite"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert modules.exists(), f"rtctl exited without writing sys.modules (rc {proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc, json.loads(modules.read_text())


def daemon_log(stderr: str) -> str:
    return "\n".join(line for line in stderr.splitlines() if not IMPORTTIME.match(line))


def assert_ran_against_the_dsp(proc: subprocess.CompletedProcess, dsp: DspProcess, log: Path) -> None:
    """Exit 0, the valve enabled and then disabled by the daemon's commands, the DSP's position logged."""
    assert proc.returncode == 0, daemon_log(proc.stderr)[-3000:]
    dsp.wait_event(event="state", state="ENABLED", reason="enable")
    dsp.wait_event(event="state", state="IDLE", reason="disable")
    y_mm = pd.read_csv(log, comment="#")["y_meas_mm"]
    assert len(y_mm) > 10, f"only {len(y_mm)} cycles logged"
    assert y_mm.iloc[0] == pytest.approx(X0_MM, abs=X0_TOLERANCE_MM) and y_mm.notna().all()


def assert_no_simulated_world(proc: subprocess.CompletedProcess, modules: list[str]) -> None:
    world = [m for m in modules if in_world(m)]
    chains = import_chains(proc.stderr)
    assert not world, "rtctl run on a rig driver imported the simulated world:\n" + "\n".join(
        f"  {m}" + (f" (pulled in by {' <- '.join(chains[m])})" if chains.get(m) else " (a lazy import, at run time)")
        for m in world)


def test_serial_run_imports_no_simulator(tmp_path):
    with DspProcess("--transport", "serial", "--port", "pty", "--initial-position-mm", str(X0_MM),
                    "--watchdog-ms", str(DSP_WATCHDOG_MS)) as dsp:
        proc, modules = rtctl_run(tmp_path, "--config", str(relaxed_config(tmp_path, "serial-dsp.yaml")),
                                  "--port", dsp.port)
        assert_ran_against_the_dsp(proc, dsp, tmp_path / "run.csv")
    assert "rtctl.drivers.backends.serial_driver" in modules
    assert_no_simulated_world(proc, modules)


def test_can_run_imports_no_simulator(tmp_path):
    # python-can's slcan bus sleeps 2 s after opening by default: not needed on a pty.
    cfg = relaxed_config(tmp_path, "can-dsp.yaml", "driver: {bus_sleep_after_open: 0}\n")
    with DspProcess("--transport", "slcan", "--port", "pty", "--initial-position-mm", str(X0_MM),
                    "--watchdog-ms", str(DSP_WATCHDOG_MS)) as dsp:
        proc, modules = rtctl_run(tmp_path, "--config", str(cfg), "--port", dsp.port)
        assert_ran_against_the_dsp(proc, dsp, tmp_path / "run.csv")
    assert "rtctl.drivers.backends.can_driver" in modules and "can" in modules
    assert_no_simulated_world(proc, modules)


def test_loopback_run_imports_the_simulator(tmp_path):
    """The same check on the loopback driver, which must load the plant: it can see a hil import."""
    proc, modules = rtctl_run(tmp_path, "--config", str(relaxed_config(tmp_path, "testbed.yaml")),
                              "--driver", "loopback")
    assert proc.returncode == 0, daemon_log(proc.stderr)[-3000:]
    assert "rtctl.hil.plant.hydraulics" in modules and "rtctl.drivers.backends.loopback" in modules
    assert "rtctl.hil.plant.hydraulics" in import_chains(proc.stderr)   # importtime saw it as well
    with pytest.raises(AssertionError, match="rtctl.hil.plant.hydraulics"):
        assert_no_simulated_world(proc, modules)
