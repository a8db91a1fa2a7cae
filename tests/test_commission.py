"""`rtctl commission` end to end against the virtual DSP as a separate process over a pty,
through the config's own serial driver: on a DSP wired wrong (valve leads swapped, the
encoder's zero 12.34 mm off the retracted stop, a valve 0.3 mA off null) it finds each and
writes the correction into the rig config, and the daemon then runs that rig right; on a
rig wired right it writes the identity; a second run resumes (nothing done twice, `--redo`
reruns a step with the corrections already written); bad input is one line, exit 2.

Each DSP runs SCHED_FIFO 49 and the rig's daemon section asks 50 for the host, as the daemon
tests run: the commissioning loop is the host's, at the loop rate."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import ROOT, run_cli
from support.daemon import ctl, wait_up
from support.dsp import DspProcess

MISWIRED = ("--swap-valve-leads", "--encoder-zero-mm", "12.34", "--null-bias-ma", "0.3")
ZERO_CURRENT = ("--safe-action", "zero-current")   # docs/commissioning.md: until the polarity is known
REALTIME_S = "1"


def _rig(tmp_path):
    rig = tmp_path / "rig.yaml"
    assert run_cli("init", str(rig)).returncode == 0
    # as conftest.daemon_config: a shared host's stalls (up to 1 s) ridden through, here also by
    # the heartbeat check (1 s + its own three lost heartbeats): this test is about the wiring
    rig.write_text(rig.read_text() + "daemon:\n  sched_fifo_priority: 50\nenvelope:\n  host_stall_ms: 1000\n"
                   "safety:\n  heartbeat_timeout_ms: 1350\n")
    return rig


def _dsp(rig, *wiring: str) -> DspProcess:
    return DspProcess("--config", str(rig), "--transport", "serial", "--port", "pty", *ZERO_CURRENT, *wiring)


def _commission(rig, port, *extra: str):
    return run_cli("commission", str(rig), "--port", port, "--yes", "--realtime-s", REALTIME_S, *extra, timeout=120)


def test_a_miswired_rig_is_found_out_written_and_then_runs_right(tmp_path):
    from rtctl.config import load_config

    rig = _rig(tmp_path)
    with _dsp(rig, *MISWIRED) as dsp:
        proc = _commission(rig, dsp.port, "--moved", "retract")   # + current retracts: the leads
        assert proc.returncode == 0, proc.stdout + proc.stderr
        cfg = load_config(rig)
        opts = cfg.driver.options
        assert (opts["current_sign"], opts["position_sign"]) == (-1, 1)
        assert opts["position_offset_mm"] == pytest.approx(-12.34, abs=0.02)       # two counts
        assert cfg.model.valve_null_bias_a * 1e3 == pytest.approx(0.3, abs=0.02)
        assert cfg.limits.safe_current_a == pytest.approx(-cfg.model.valve_null_bias_a)
        record = json.loads((tmp_path / "rig.yaml.commission.json").read_text())
        rt = record["realtime"]   # the verdict is the load's; it must follow from what was measured
        assert sum(rt["histogram"].values()) == rt["wakeups"] > 0
        assert rt["verdict"] == ("PASS" if rt["max_us"] <= 1e3 * rt["blind_at_limit_ms"] else
                                 "MARGINAL" if rt["max_us"] <= 1e3 * rt["blind_at_rest_ms"] else "FAIL")
        assert record["jog"]["final_mm"] == pytest.approx(37.5, abs=0.05)
        assert "# rtctl commission, polarity" in rig.read_text()    # the user's lines stay, results commented
        # the daemon on the commissioned rig: positions true, + current extends, a set-point reached
        sock = tmp_path / "c.sock"
        run = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(rig), "--port", dsp.port,
                                "--socket", str(sock), "--duration-s", "60"],
                               cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        try:
            st = wait_up(sock, run)
            # idle since the commissioning, the board's zero-current null (0) let the 0.3 mA bias drift it
            assert 30.0 < st["position_mm"] < 45.0 and st["device_faults"] == [], st
            ctl(sock, "reference", "50")
            for _ in range(100):
                st = ctl(sock, "status")
                if abs(st["position_mm"] - 50.0) < 0.1:
                    break
                subprocess.run(["sleep", "0.05"])
            assert st["position_mm"] == pytest.approx(50.0, abs=0.1) and st["fault"] is None, st
            ctl(sock, "stop")
            assert run.wait(30) == 0, run.stderr.read()
        finally:
            run.kill()
            run.wait()


def test_a_rig_wired_right_gets_the_identity_and_a_second_run_resumes(tmp_path):
    from rtctl.config import load_config

    rig = _rig(tmp_path)
    with _dsp(rig) as dsp:
        proc = _commission(rig, dsp.port, "--moved", "extend")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        cfg = load_config(rig)
        assert (cfg.driver.options["current_sign"], cfg.driver.options["position_sign"]) == (1, 1)
        assert cfg.driver.options["position_offset_mm"] == pytest.approx(0.0, abs=0.02)
        assert abs(cfg.model.valve_null_bias_a) < 0.02e-3
        again = _commission(rig, dsp.port)           # every step done: nothing moves, no --moved asked
        assert again.returncode == 0 and "jog" in again.stdout and "polarity:" not in again.stderr
        redo = _commission(rig, dsp.port, "--redo", "null-bias")   # with the corrections written
        assert redo.returncode == 0, redo.stdout + redo.stderr
        assert "null-bias:" in redo.stderr and "zero:" not in redo.stderr


def test_a_board_holding_position_is_refused_before_the_polarity_pulse(tmp_path):
    """With the valve's polarity unknown the board's own hold may drive the wrong way: refused."""
    rig = _rig(tmp_path)
    with DspProcess("--config", str(rig), "--transport", "serial", "--port", "pty", "--safe-action", "hold") as dsp:
        proc = _commission(rig, dsp.port, "--moved", "extend")
    assert proc.returncode == 4 and "parameter 10" in proc.stderr, proc.stderr
    assert "current_sign" not in rig.read_text()


def test_a_wrong_port_fails_at_once_before_the_real_time_check(tmp_path):
    import time

    rig = _rig(tmp_path)
    t0 = time.perf_counter()
    proc = run_cli("commission", str(rig), "--port", str(tmp_path / "no-such-port"), "--yes", "--moved", "extend",
                   "--realtime-s", "30")
    assert proc.returncode == 3 and "cannot open" in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert time.perf_counter() - t0 < 20.0          # the 30 s real-time check did not run
    assert "current_sign" not in rig.read_text()


@pytest.mark.parametrize("argv, message", [
    (["commission", "serial-dsp.yaml", "--yes", "--moved", "extend"], "file not found"),
    (["commission", "{loopback}", "--yes", "--moved", "extend"], "commissioning talks to a board"),
    (["commission", "{rig}", "--moved", "extend"], "give --yes"),
    (["commission", "{rig}", "--yes"], "give --moved extend|retract"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_work(tmp_path, argv, message):
    rig = _rig(tmp_path)
    loopback = tmp_path / "loop.yaml"
    loopback.write_text("extends: testbed.yaml\n")
    proc = run_cli(*[a.format(rig=rig, loopback=loopback) for a in argv])
    assert proc.returncode == 2 and message in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "rig.yaml.commission.json").exists()


def test_over_can_a_reversed_encoder_is_found_too(tmp_path):
    """The CAN config between two processes (udp_multicast, a bus of this test's own), the
    encoder counting down as the piston extends and reading 60 mm at the retracted stop."""
    import os
    import random

    from rtctl.config import load_config

    group = f"239.74.164.{random.Random(os.getpid()).randrange(10, 250)}"
    rig = tmp_path / "rig.yaml"
    assert run_cli("init", str(rig), "--from", "can-dsp").returncode == 0
    text = rig.read_text().replace("interface: slcan", "interface: udp_multicast")
    rig.write_text(text.replace("channel: /dev/ttyACM0", f"channel: {group}")
                   + "daemon:\n  sched_fifo_priority: 50\n")
    with DspProcess("--config", str(rig), "--transport", "can", *ZERO_CURRENT, "--reverse-encoder",
                    "--encoder-zero-mm", "60", "--null-bias-ma", "-0.2"):
        proc = run_cli("commission", str(rig), "--yes", "--moved", "extend", "--realtime-s", REALTIME_S, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cfg = load_config(rig)
    opts = cfg.driver.options
    assert (opts["current_sign"], opts["position_sign"]) == (1, -1)
    assert opts["position_offset_mm"] == pytest.approx(60.0, abs=0.02)
    assert cfg.model.valve_null_bias_a * 1e3 == pytest.approx(-0.2, abs=0.02)
