"""The device's safe action (rtctl.core.safe_action, hil/plant/device.py): where the nozzle ends
up when the valve stops following the host, through the real loop, the virtual DSP on a pty and
the device core directly."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.controllers.model import third_order_model
from rtctl.core.params import DisturbanceParams
from rtctl.core.safe_action import CENTER, HOLD, ZERO_CURRENT, SafeAction
from rtctl.drivers.wire import protocol
from rtctl.hil.plant import faults as F
from rtctl.hil.plant.servo import SimulatedServo
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil
from tests.support.dsp import DspProcess, spin

CONFIG_PATH = Path(__file__).resolve().parents[1] / "configs" / "testbed.yaml"
CFG = load_config("testbed")
DT = 1e-3
X_MID = 0.0375
LOAD_N = 3000.0
KV = third_order_model(CFG.model).velocity_gain_m_s_per_a


def with_action(action: int):
    limits = dataclasses.replace(CFG.limits, safe_action=dataclasses.replace(CFG.limits.safe_action, action=action))
    return dataclasses.replace(CFG, limits=limits)


def test_the_config_derives_the_hold_law_from_the_valve_gain():
    sa = CFG.limits.safe_action
    assert sa.action == HOLD
    assert sa.gain_a_per_m == pytest.approx(2 * 10.0 / KV)          # 2.54 mA/mm
    assert sa.integral_a_per_m_s == pytest.approx(100.0 / KV)       # 12.7 mA/(mm s)
    assert sa.limit_a == pytest.approx(1.0 * CFG.model.rated_current_a)    # the envelope's load needs it


def loaded_run(action: int, fault: str) -> tuple[float, float]:
    """Hold 37.5 mm, a 3 kN load step at 0.5 s, `fault` at 1.5 s latched on the host: the largest
    excursion of the true position from where it was at detection over the next 10 s, and the
    position at detection."""
    base = load_scenario("load-step", CFG.model.stroke_m)
    scenario = dataclasses.replace(base, duration_s=12.0, disturbance=DisturbanceParams(
        constant_n=0.0, step_n=LOAD_N, step_time_s=0.5))
    run = run_hil(with_action(action), scenario, "pid", faults=F.parse_faults([fault]))
    row = next(r for r in run.faults if r["cycle"] is not None)
    x = run.recorder.column("x_true_m")[:run.recorder.count]
    detected = row["cycle"]
    after = x[detected:detected + int(10.0 * run.rate_hz)]
    assert len(after) >= int(9.9 * run.rate_hz)
    return float(np.max(np.abs(after - x[detected]))), float(x[detected])


@pytest.mark.parametrize("fault", ["jump@1.5", "link-loss@1.5"])
def test_hold_keeps_the_nozzle_within_1_mm_for_10_s_after_a_fault(fault):
    held, x_det = loaded_run(HOLD, fault)
    drift, _ = loaded_run(ZERO_CURRENT, fault)
    print(f"{fault}: hold {held * 1e3:.3f} mm, zero-current {drift * 1e3:.1f} mm")
    assert abs(x_det - X_MID) < 5e-3   # the PID's steady error under 3 kN (3.3 mm)
    assert held < 1e-3
    assert drift > 10e-3            # the load takes it into an end stop


def test_the_dsp_holds_when_the_host_stops_sending():
    """Kill the host side: the virtual DSP's watchdog trips and it holds under 3 kN for 2 s."""
    from rtctl.drivers.backends.serial_driver import SerialDriver
    with DspProcess("--transport", "serial", "--port", "pty", "--initial-position-mm", "37.5",
                    "--force-n", str(LOAD_N), "--safe-action", "hold") as dsp:
        with SerialDriver(dsp.port) as d:
            assert d.status().extra["device_safe_action"] == HOLD          # read at the handshake
            assert d.request_param(protocol.PARAM_HOLD_GAIN_A_PER_M) == pytest.approx(
                CFG.limits.safe_action.gain_a_per_m, rel=1e-6)
            fb = d.read()
            for _ in range(300):        # a host P loop near mid-stroke
                fb = d.read()
                spin(d, 1, 5.0 * (X_MID - fb.position_m), True)
            x_stop = d.read().position_m
            dsp.wait_event(state="SAFE_FAULT", reason="watchdog")
            worst, end = 0.0, time.monotonic() + 2.0
            while time.monotonic() < end:
                fb = d.read()
                worst = max(worst, abs(fb.position_m - x_stop))
                time.sleep(0.005)
            assert d.device_state == protocol.STATE_SAFE_FAULT and d.device_lock
    print(f"DSP hold: {worst * 1e3:.3f} mm")
    assert worst < 1e-3


def servo(action: int = HOLD, *, rate_hz: float = 1000.0, flow: float = 1.0, force_n: float = LOAD_N,
          bias_a: float = 0.0, safe_current_a: float = 0.0) -> SimulatedServo:
    plant = dataclasses.replace(CFG.plant, area_gradient_m=CFG.plant.area_gradient_m * flow,
                                valve_null_bias_a=bias_a)
    sa = dataclasses.replace(CFG.limits.safe_action, action=action)
    return SimulatedServo(plant, CFG.encoder, 1.0 / rate_hz, DisturbanceParams(constant_n=force_n), X_MID,
                          safe_current_a=safe_current_a, safe_action=sa)


def trajectory(s: SimulatedServo, seconds: float) -> np.ndarray:
    out = np.empty(round(seconds / s.period_s))
    for k in range(len(out)):
        s.step()
        out[k] = s.sample_x_m
    return out


@pytest.mark.parametrize("rate_hz", [250.0, 500.0, 1000.0, 2000.0])
@pytest.mark.parametrize("flow", [0.6, 1.4])
def test_the_hold_settles_at_every_rate_and_flow_edge(rate_hz, flow):
    """A 3 kN load from the moment the device goes safe: the hold settles back, no oscillation."""
    x = trajectory(servo(rate_hz=rate_hz, flow=flow), 4.0)
    e = x - X_MID
    assert np.max(np.abs(e)) < 1e-3
    tail = e[len(e) // 2:]
    assert np.max(np.abs(tail)) < 0.05e-3          # settled to a few counts
    assert np.ptp(tail[-len(tail) // 4:]) <= 2 * CFG.encoder.resolution_m


@pytest.mark.parametrize("bias_ma", [-3.0, 3.0])
def test_a_valve_null_bias_is_compensated(bias_ma):
    """The config's safe current is minus the identified null bias (rtctl.runtime.bounds: the
    null current is -valve_null_bias): hold stays within 1 mm, with and without the load."""
    bias = bias_ma * 1e-3
    x = trajectory(servo(bias_a=bias, safe_current_a=-bias, force_n=0.0), 10.0)
    assert np.max(np.abs(x - X_MID)) < 0.1e-3
    x = trajectory(servo(bias_a=bias, safe_current_a=-bias), 10.0)
    assert np.max(np.abs(x - X_MID)) < 1e-3
    x = trajectory(servo(bias_a=bias, safe_current_a=0.0, force_n=0.0), 10.0)   # uncompensated
    assert np.max(np.abs(x - X_MID)) < 1e-3        # the integral takes up a bias within the clamp


def test_zero_current_drifts_into_an_end_stop():
    x = trajectory(servo(ZERO_CURRENT), 10.0)
    assert np.max(np.abs(x - X_MID)) > 30e-3


def test_center_moves_to_mid_stroke_at_its_slew():
    s = servo(CENTER, force_n=0.0)
    s.x0_m = 0.0175
    s.reset()
    x = trajectory(s, 1.0)
    rate = CFG.limits.safe_action.center_rate_m_s
    assert np.max(np.diff(x)) / s.period_s < 1.5 * rate       # no jump: the target slews
    x = np.concatenate([x, trajectory(s, 2.5)])
    assert abs(x[-1] - X_MID) < 0.5e-3


def test_with_the_encoder_invalid_the_device_applies_the_null_and_locks():
    s = servo(HOLD, safe_current_a=0.0012)
    s.step()
    s.device.inject(F.NAN)
    for _ in range(10):
        s.step()
        assert s.device.current_a == 0.0012
    assert s.device.lock
    hb = protocol.HEARTBEAT.decode(s.device.heartbeat_word().to_bytes(8, "little"))
    assert hb["lock"] == 1 and hb["state"] == protocol.STATE_IDLE


def test_enabled_follows_the_host_and_releases_the_lock():
    s = servo(HOLD)
    s.device.command(1, True, 0.004, 0.0)
    s.step()
    assert s.device.current_a == 0.004 and not s.device.lock
    s.device.command(2, False, 0.0, s.time_s)      # a host request to go safe: hold from here
    x = trajectory(s, 2.0)
    assert s.device.lock and abs(x[-1] - x[0]) < 1e-3


def test_the_clamp_bounds_a_broken_reading():
    """A reading far off the target (a wrong sign, a miscount) cannot drive more than the clamp."""
    sa = SafeAction.derive("hold", KV, CFG.model.rated_current_a)
    s = servo(HOLD, force_n=0.0)
    s.device.safe_action = sa
    s.step()
    s.device.inject(F.JUMP)
    s.device._jump = 2000           # 20 mm off
    s.step()
    assert abs(s.device.current_a) <= sa.limit_a + 1e-12


@pytest.mark.parametrize("line, ok", [("safe_action: center", True), ("safe_action: zero-current", True),
                                      ("safe_action: sideways", False), ("hold_limit_share: 1.5", False),
                                      ("hold_bandwidth_rad_s: 0", False)])
def test_the_config_accepts_the_actions_and_refuses_the_rest(tmp_path, line, ok):
    from rtctl.core.schema import ConfigError
    text = CONFIG_PATH.read_text()
    key = line.split(":")[0]
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"  {key}:")]
    i = lines.index("limits:")
    lines.insert(i + 1, f"  {line}")
    path = tmp_path / "c.yaml"
    path.write_text("\n".join(lines) + "\n")
    if ok:
        assert load_config(str(path)).limits.safe_action.name == line.split(": ")[1]
    else:
        with pytest.raises(ConfigError, match=f"limits.{key}"):
            load_config(str(path))


def test_the_hold_takes_over_the_current_of_a_still_piston_only():
    """The device core watches its own reading while ENABLED: a piston that stayed within
    TAKEOVER_BAND_M for the take-over window (1 / w_h) held a load, and the hold's integral starts
    from its current; a moving piston's current drove the move, and the integral starts empty."""
    from rtctl.hil.plant.device import TAKEOVER_BAND_M, DeviceCore
    from rtctl.drivers.wire.protocol import STATE_IDLE

    sa = CFG.limits.safe_action
    res = CFG.encoder.resolution_m
    for moving, expect in ((False, 0.004), (True, 0.0)):
        dev = DeviceCore(CFG.plant, CFG.encoder, safe_action=sa)
        steps = round(1.5 * sa.takeover_window_s / DT)
        for k in range(steps):
            dev.command(k + 1, True, 0.004, k * DT)
            counts = 3750 + (round(k * 0.1e-3 / res) if moving else 0)    # 100 mm/s, or still
            dev.safe_output(counts, DT)
        dev.command(steps + 1, False, 0.0, steps * DT)
        assert dev.state == STATE_IDLE
        dev.safe_output(counts, DT)
        assert dev._integral_a == pytest.approx(expect), moving
    assert TAKEOVER_BAND_M / sa.takeover_window_s == pytest.approx(0.01)   # 10 mm/s
