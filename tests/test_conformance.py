"""`rtctl conformance`: every rule passes on the Python virtual DSP (serial on a pty, CAN on
udp_multicast between two processes) and on the C reference (firmware/, built here); each
C build made to break one rule fails that rule, by name, with exit 4. Bad arguments are one
line and exit 2; a port with no device behind it is exit 3 within the answer timeout.

Each device runs SCHED_FIFO 49 and the tester 50, as the daemon tests run: a tester
preempted for half the watchdog time would make a rule inconclusive (exit 3), never pass
or fail it; the timing rules read the device's own clock (FEEDBACK.time)."""

from __future__ import annotations

import os
import pty
import random

import pytest

from conftest import CONFIGS, run_cli
from support import firmware
from support.dsp import DspProcess

RULES = ("version", "parameters", "framing", "crc", "malformed", "sequence", "watchdog", "latch",
         "fault-bits", "heartbeat", "safe-action")
TESTER = ("--sched-fifo", "50")


def _rows(stdout: str) -> dict[str, str]:
    """rule -> PASS/FAIL/N/A/INCONCLUSIVE from the table."""
    return {ln.split()[0]: ln.split()[1] for ln in stdout.splitlines() if ln.split() and ln.split()[0] in RULES}


def test_the_python_virtual_dsp_on_serial_passes_every_rule():
    with DspProcess("--config", str(CONFIGS / "serial-dsp.yaml"), "--transport", "serial", "--port", "pty") as dsp:
        proc = run_cli("conformance", "--port", dsp.port, "--config", "serial-dsp.yaml", *TESTER, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _rows(proc.stdout) == {r: "PASS" for r in RULES}, proc.stdout


def test_the_python_virtual_dsp_on_can_between_two_processes_passes_every_rule():
    group = f"239.74.163.{random.Random(os.getpid()).randrange(10, 250)}"   # this test's own bus
    with DspProcess("--config", str(CONFIGS / "can-sim.yaml"), "--transport", "can", "--channel", group):
        proc = run_cli("conformance", "--can", f"udp_multicast:{group}", "--config", "can-sim.yaml", *TESTER,
                       timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _rows(proc.stdout) == {r: "N/A" if r == "crc" else "PASS" for r in RULES}, proc.stdout


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    if firmware.compiler() is None:
        pytest.skip("no C compiler")
    out = tmp_path_factory.mktemp("fw")
    return {name: firmware.build(out, name) for name in (None, *firmware.BREAKS)}


@pytest.fixture(scope="module")
def sim_args():
    from rtctl.config import load_config

    return firmware.sim_args(load_config(CONFIGS / "serial-dsp.yaml"))


def test_the_c_reference_passes_every_rule(builds, sim_args):
    with firmware.FirmwareProcess(builds[None], *sim_args) as dev:
        proc = run_cli("conformance", "--port", dev.port, "--config", "serial-dsp.yaml", *TESTER, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _rows(proc.stdout) == {r: "PASS" for r in RULES}, proc.stdout
    assert proc.stdout.rstrip().endswith("11 passed, 0 failed")


@pytest.mark.parametrize("rule", sorted(firmware.BREAKS))
def test_a_device_built_to_break_a_rule_fails_that_rule_by_name(builds, sim_args, rule):
    with firmware.FirmwareProcess(builds[rule], *sim_args) as dev:
        proc = run_cli("conformance", "--port", dev.port, "--config", "serial-dsp.yaml", "--rule", rule, *TESTER,
                       timeout=120)
    assert proc.returncode == 4, proc.stdout + proc.stderr
    assert _rows(proc.stdout) == {rule: "FAIL"}, proc.stdout
    assert f"1 failed ({rule})" in proc.stdout


def test_a_port_with_no_device_is_exit_3_not_a_hang(tmp_path):
    master, slave = pty.openpty()
    try:
        proc = run_cli("conformance", "--port", os.ttyname(slave), "--rule", "version", timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert proc.returncode == 3 and "does not answer" in proc.stdout, proc.stdout + proc.stderr


def test_a_port_that_does_not_exist_is_one_line_and_exit_3(tmp_path):
    proc = run_cli("conformance", "--port", str(tmp_path / "no-such-port"))
    assert proc.returncode == 3 and "cannot open" in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.parametrize("args, message", [
    (["--can", "udp_multicast"], "give INTERFACE:CHANNEL"),
    (["--port", "/dev/pts/9", "--rule", "nonsense"], "invalid choice"),
    (["--port", "x", "--can", "a:b"], "not allowed with"),
])
def test_bad_arguments_are_one_line_and_exit_2(args, message):
    proc = run_cli("conformance", *args)
    assert proc.returncode == 2 and message in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
