"""The virtual DSP: its state machine on a fake clock, and the program over a real pty."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from rtctl.drivers.wire import protocol, serial_codec
from rtctl.drivers.wire.protocol import FAULT_END_STOP, FAULT_OVERCURRENT, FAULT_WATCHDOG
from rtctl.hil.dsp.runner import DspCore, DspSettings
from support.dsp import ROOT, WATCHDOG_S, DspProcess, spin, spin_until

@pytest.fixture()
def core(testbed_config):
    sent: list[tuple[int, bytes]] = []
    events: list[str] = []
    c = DspCore(testbed_config.plant, testbed_config.encoder,
                DspSettings(node_id=1, feedback_rate_hz=500.0, heartbeat_rate_hz=10.0,
                            watchdog_s=WATCHDOG_S, safe_current_a=0.0, x0_m=0.03),
                lambda cid, p: sent.append((cid, p)), on_event=events.append)
    c.sent, c.events = sent, events
    c.start(100.0)
    return c


def command(core: DspCore, seq: int, enable: bool, current_a: float, now_s: float) -> None:
    buf = bytearray(6)
    protocol.pack_command(buf, 0, seq, enable, current_a)
    core.receive(protocol.CMD_COMMAND, bytes(buf), now_s)


def run_ticks(core: DspCore, t0: float, n: int) -> float:
    for k in range(n):
        core.tick(t0 + k * core.period_s)
    return t0 + n * core.period_s


def test_feedback_and_heartbeat_rates_and_content(core):
    run_ticks(core, 100.0, 100)          # 0.1 s at 1 kHz
    fb = [protocol.FEEDBACK.decode(p) for c, p in core.sent if c == protocol.CMD_FEEDBACK]
    hb = [protocol.HEARTBEAT.decode(p) for c, p in core.sent if c == protocol.CMD_HEARTBEAT]
    assert len(fb) == 50 and len(hb) == 1
    assert [f["seq"] for f in fb] == list(range(50))
    assert fb[0]["position"] == 3000                       # 30 mm at 0.01 mm per count
    assert fb[10]["time"] == pytest.approx(0.020, abs=1e-5)
    assert hb[0]["state"] == protocol.STATE_IDLE


def test_enabled_current_moves_the_piston_and_echoes_seq(core):
    t = 100.0
    for k in range(200):
        command(core, k & 0xFF, True, 0.005, t)
        core.tick(t)
        t += core.period_s
    assert core.device.state == protocol.STATE_ENABLED
    last = protocol.FEEDBACK.decode(core.sent[-1][1] if core.sent[-1][0] == protocol.CMD_FEEDBACK
                                    else core.sent[-2][1])
    assert last["position"] > 3000 + 50        # moved > 0.5 mm in 0.2 s at a quarter of rated current
    assert last["cmd_seq"] in (198, 199)


def test_watchdog_trips_latches_and_needs_an_enable_edge(core):
    t = 100.0
    command(core, 1, True, 0.004, t)
    t = run_ticks(core, t, 1)
    assert core.device.state == protocol.STATE_ENABLED and core.device.current_a == 0.004
    t = run_ticks(core, t, int(WATCHDOG_S / core.period_s) + 2)
    assert core.device.state == protocol.STATE_SAFE_FAULT
    d = core.device
    assert d.current_a == 0.0 and d.faults & FAULT_WATCHDOG and d.watchdog_trips == 1
    assert "reason=watchdog" in core.events[-1]
    for seq in range(2, 20):                      # a host that keeps sending enable=1 ...
        command(core, seq, True, 0.004, t)
        t = run_ticks(core, t, 1)
    assert core.device.state == protocol.STATE_SAFE_FAULT and core.device.current_a == 0.0  # ... stays safe
    command(core, 20, False, 0.0, t)
    assert core.device.state == protocol.STATE_IDLE and not core.device.faults & FAULT_WATCHDOG
    command(core, 21, True, 0.004, t)
    assert core.device.state == protocol.STATE_ENABLED and core.device.current_a == 0.004


def test_watchdog_trips_no_earlier_than_its_time(core):
    command(core, 1, True, 0.001, 100.0)
    run_ticks(core, 100.0, int(WATCHDOG_S / core.period_s) - 1)
    assert core.device.state == protocol.STATE_ENABLED


def test_repeated_command_does_not_feed_the_watchdog(core):
    t = 100.0
    for _ in range(int(WATCHDOG_S / core.period_s) + 5):
        command(core, 7, True, 0.001, t)          # the same frame over and over
        core.tick(t)
        t += core.period_s
    assert core.device.state == protocol.STATE_SAFE_FAULT and core.device.repeats > 0


def test_overcurrent_is_clamped_and_flagged(core, testbed_config):
    command(core, 1, True, 0.5, 100.0)
    assert core.device.current_a == testbed_config.plant.rated_current_a
    assert core.device.faults & FAULT_OVERCURRENT
    command(core, 2, True, -0.001, 100.001)
    assert core.device.current_a == -0.001 and not core.device.faults & FAULT_OVERCURRENT


def test_end_stop_fault_bit(testbed_config):
    c = DspCore(testbed_config.plant, testbed_config.encoder, DspSettings(x0_m=0.0), lambda *a: None)
    c.start(0.0)
    c.tick(0.0)
    assert c.device.faults & FAULT_END_STOP


def test_version_and_param_read_back(core, testbed_config):
    core.receive(protocol.CMD_VERSION_REQUEST, b"", 100.0)
    core.receive(protocol.CMD_PARAM_READ, protocol.PARAM_READ.encode(
        param_id=protocol.PARAM_WATCHDOG_S), 100.0)
    core.receive(protocol.CMD_PARAM_READ, protocol.PARAM_READ.encode(
        param_id=protocol.PARAM_ENCODER_RESOLUTION_M), 100.0)
    (c1, v), (c2, p1), (c3, p2) = core.sent
    assert c1 == protocol.CMD_FW_VERSION
    assert protocol.FW_VERSION.decode(v)["protocol"] == protocol.PROTOCOL_VERSION
    assert protocol.PARAM_VALUE.decode(p1)["value"] == pytest.approx(WATCHDOG_S, rel=1e-6)
    assert protocol.PARAM_VALUE.decode(p2)["value"] == pytest.approx(
        testbed_config.encoder.resolution_m, rel=1e-6)


def test_late_wake_up_integrates_the_missed_periods(core):
    core.tick(100.0)
    steps = core.plant_steps
    core.tick(100.0 + 0.0105)                # woke up 10 periods late
    assert core.plant_steps - steps == 10 and core.overruns == 1


def test_feedback_time_is_the_plant_time_of_the_sample(core):
    # A late tick integrates the missed periods; the frame it sends carries the plant state at
    # the last period boundary before the wake-up and that boundary's time (not the wall time),
    # because the host integrates its observers over these intervals.
    core.tick(100.0)
    core.tick(100.0 + 0.0057)                # 5.7 ms late: the plant integrates up to 6 ms
    fb = [protocol.FEEDBACK.decode(p) for c, p in core.sent if c == protocol.CMD_FEEDBACK]
    assert fb[-1]["time"] == pytest.approx(0.005, abs=1e-9)


# --- the program ------------------------------------------------------------------------

def test_bad_port_gives_one_line_error():
    out = subprocess.run([sys.executable, "-m", "rtctl.hil.dsp", "--transport", "serial", "--port",
                          "/nonexistent/tty"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.startswith("rtctl: ") and out.stderr.count("\n") == 1
    assert "Traceback" not in out.stderr


CONTROLLER = textwrap.dedent("""
    import sys, time
    from rtctl.drivers.backends.serial_driver import SerialDriver
    d = SerialDriver(sys.argv[1])
    d.open()
    print("running", flush=True)
    t = time.monotonic()
    while True:
        d.read()
        d.write(0.002, True)
        t += 0.001
        time.sleep(max(0.0, t - time.monotonic()))
""")


def test_sigkill_of_the_controller_puts_the_dsp_in_its_safe_state():
    with DspProcess("--transport", "serial", "--port", "pty", "--initial-position-mm", "30",
                    "--watchdog-ms", str(WATCHDOG_S * 1e3)) as dsp:
        ctl = subprocess.Popen([sys.executable, "-c", CONTROLLER, dsp.port], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert ctl.stdout.readline().strip() == "running", ctl.stderr.read()
            dsp.wait_event(state="ENABLED")
            time.sleep(0.3)                       # the loop runs: commands keep the DSP enabled
            t_kill = time.monotonic()
            os.kill(ctl.pid, signal.SIGKILL)
            trip = dsp.wait_event(state="SAFE_FAULT")
        finally:
            ctl.kill()
            ctl.wait()
        assert trip["reason"] == "watchdog"
        assert float(trip["current_a"]) == 0.0 and int(trip["faults"]) & FAULT_WATCHDOG
        t_trip = float(trip["t_mono"])
        # The trip follows the last command by the watchdog time plus one DSP period, and
        # so the kill by no more than that (slack: a loaded 2-core machine). Both times are
        # logged to the microsecond, so the difference is known to 1 us.
        since_cmd = t_trip - float(trip["last_cmd_mono"])
        assert WATCHDOG_S - 1e-6 <= since_cmd <= WATCHDOG_S + 0.05
        assert t_trip - t_kill <= WATCHDOG_S + 0.1

        # A new controller that only sends enable=1 does not re-energise the valve ...
        from rtctl.drivers.backends.serial_driver import SerialDriver
        with SerialDriver(dsp.port) as d:
            assert spin_until(d, lambda: d.device_state >= 0, 0.002)      # a heartbeat arrived
            spin(d, 150, 0.002)
            assert d.device_state == protocol.STATE_SAFE_FAULT
            assert d.feedback.device_faults & FAULT_WATCHDOG
            assert d.status().extra["device_watchdog_trips"] == 1
            # ... an enable edge does.
            d.write(0.0, False)
            d.write(0.002, True)
            dsp.wait_event(state="ENABLED")


def test_serial_frames_are_small():
    assert len(serial_codec.encode_frame(protocol.CMD_FEEDBACK, protocol.FEEDBACK.encode({}))) <= 13
    assert len(serial_codec.encode_frame(protocol.CMD_COMMAND, protocol.COMMAND.encode({}))) <= 11
