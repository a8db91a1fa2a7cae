"""Output limits and input checks (rtctl.runtime.safety) and their config section.

The input checks' thresholds are derived (rtctl.runtime.bounds); the figures asserted here are
the test bed's at 1 kHz (docs/safety.md), tests/test_safety_physics.py shows each on the plant.
"""

from __future__ import annotations

import copy
import math

import pytest

from conftest import CONFIGS, shipped_config
from rtctl.drivers.base import Feedback
from rtctl.drivers.wire.protocol import FAULT_END_STOP, FAULT_SENSOR, FAULT_WATCHDOG
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.runtime import safety as S
from rtctl.runtime.bounds import SafetyBounds
from rtctl.config import parse_config
from rtctl.core.schema import ConfigError, load_yaml

DT = 1e-3


def cfg_with(**safety) -> dict:
    data = copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))
    data["safety"].update(safety)
    return data


def parsed(data: dict) -> S.SafetyConfig:
    return parse_config(data, "bad.yaml").safety


@pytest.fixture(scope="module")
def sc() -> S.SafetyConfig:
    return shipped_config().safety


def bounds(sc: S.SafetyConfig) -> SafetyBounds:
    return SafetyBounds.from_config(shipped_config(), DT, sc)


def checks(sc: S.SafetyConfig) -> S.InputChecks:
    return S.InputChecks(sc, bounds(sc), shipped_config().model.stroke_m)


def fb(y_m: float, seq: int, *, age_s: float = 0.0, faults: int = 0, fresh: bool = True,
       device_time_s: float | None = None) -> Feedback:
    t = seq * DT if device_time_s is None else device_time_s
    return Feedback(position_m=y_m, seq=seq, device_time_s=t, age_s=age_s,
                    device_faults=faults, fresh=fresh)


# --- config -------------------------------------------------------------------------------

def test_shipped_section_in_si(sc):
    assert sc.current_slew_a_per_s == pytest.approx(20.0)           # 20 mA/ms
    assert (sc.soft_stroke_min_m, sc.soft_stroke_max_m) == pytest.approx((1.5e-3, 73.5e-3))
    assert sc.blind_budget_m == pytest.approx(0.5e-3) and sc.device_watchdog_s == pytest.approx(0.1)
    assert sc.noise_sigmas == 5.0 and sc.freeze_travel_counts == 3
    assert sc.heartbeat_timeout_s == pytest.approx(0.35)
    assert sc.device_fault_mask == FAULT_WATCHDOG | FAULT_SENSOR | S.DEVICE_BITS["overcurrent"]


@pytest.mark.parametrize("change, key, words", [
    ({"soft_stroke_min_mm": 40.0, "soft_stroke_max_mm": 30.0}, "safety.soft_stroke_max_mm", "must be >"),
    ({"soft_stroke_max_mm": 80.0}, "safety.soft_stroke_max_mm", "<= 75"),
    ({"current_slew_ma_per_ms": 0.0}, "safety.current_slew_ma_per_ms", "must be > 0"),
    ({"freeze_travel_counts": 2.5}, "safety.freeze_travel_counts", "integer"),
    ({"blind_budget_mm": 0.0}, "safety.blind_budget_mm", "must be > 0"),
    ({"noise_sigmas": -1.0}, "safety.noise_sigmas", ">= 0"),
    ({"device_watchdog_ms": 0.0}, "safety.device_watchdog_ms", "must be > 0"),
    ({"stale_periods": 3}, "safety.stale_periods", "unknown key"),     # the counts are gone
    ({"freeze_current_ma": 2.0}, "safety.freeze_current_ma", "unknown key"),
    ({"device_fault_bits": ["watchdog", "smoke"]}, "safety.device_fault_bits", "unknown fault bit 'smoke'"),
    ({"device_fault_bits": "watchdog"}, "safety.device_fault_bits", "must be a list"),
    ({"heartbeat_timeout_ms": float("nan")}, "safety.heartbeat_timeout_ms", "finite"),
    ({"stale_period": 3}, "safety.stale_period", "unknown key"),
])
def test_bad_values_are_one_line_naming_the_key(change, key, words):
    with pytest.raises(ConfigError) as err:
        parsed(cfg_with(**change))
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"bad.yaml: {key}: ") and words in msg


def test_missing_section_and_missing_key():
    data = cfg_with()
    del data["safety"]["blind_budget_mm"]
    with pytest.raises(ConfigError, match=r"^bad.yaml: safety.blind_budget_mm: missing$"):
        parsed(data)
    del data["safety"]
    with pytest.raises(ConfigError, match=r"^bad.yaml: safety: missing"):
        parsed(data)


# --- output limits ------------------------------------------------------------------------

def test_clamp_slew_and_soft_stroke(sc):
    lim = S.OutputLimits(sc, shipped_config().limits, DT)
    mid = 0.03
    assert lim.apply(0.005, mid, 0.0) == 0.005 and lim.active == 0
    assert lim.apply(0.5, mid, 0.019) == pytest.approx(0.020) and lim.active == S.CLAMPED
    # slew: 20 A/s x 1 ms = 20 mA per period
    assert lim.apply(-0.020, mid, 0.015) == pytest.approx(-0.005) and lim.active == S.SLEWED
    assert lim.apply(0.020, mid, -0.020) == pytest.approx(0.0, abs=1e-15)
    assert lim.apply(0.020, mid, -0.019) == pytest.approx(0.001)


@pytest.mark.parametrize("y_mm, u_ma, passed_ma", [
    (74.0, 5.0, 0.0),      # upper zone: no current further out
    (74.0, -5.0, -5.0),    # ... current back in passes
    (73.5, 5.0, 0.0),      # the boundary belongs to the zone
    (73.4, 5.0, 5.0),
    (1.0, -5.0, 0.0),      # lower zone, mirrored
    (1.0, 5.0, 5.0),
    (-0.2, -5.0, 0.0),
])
def test_soft_stroke_zones(sc, y_mm, u_ma, passed_ma):
    lim = S.OutputLimits(sc, shipped_config().limits, DT)
    assert lim.apply(u_ma * 1e-3, y_mm * 1e-3, u_ma * 1e-3) == pytest.approx(passed_ma * 1e-3)
    assert bool(lim.active & S.SOFT_STROKE) == (passed_ma != u_ma)


def test_soft_stroke_keeps_a_full_speed_piston_off_the_end_stop(sc):
    """Full current towards the upper stop, limited: the piston stops inside the zone."""
    cfg = shipped_config()
    drv = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, 0.03)
    drv.open()
    lim = S.OutputLimits(sc, cfg.limits, DT)
    u = 0.0
    for _ in range(800):
        u = lim.apply(cfg.limits.current_limit_a, drv.read().position_m, u)
        drv.write(u, True)
    assert drv.plant.end_stop_hits == 0
    assert sc.soft_stroke_max_m <= drv.plant.x_m < cfg.plant.stroke_m - 0.5e-3


# --- input checks -------------------------------------------------------------------------

def test_full_speed_travel_trips_nothing(sc):
    """Rated current across the stroke and back: speed, quantisation and end stops are plausible."""
    cfg = shipped_config()
    drv = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, 0.0)
    drv.open()
    ic = checks(sc)
    t = 0.0
    for k in range(1200):
        u = 0.02 if k < 600 else -0.02
        assert ic.check(drv.read(), u, t) == S.OK, ic.describe(ic.code)
        drv.write(u, True)
        t += DT
    assert drv.plant.end_stop_hits >= 1      # the end stop was hit, and that is no fault


def test_jump_limit_is_the_top_speed_the_oil_compliance_noise_and_a_count(sc):
    """v_top T + 2 dF / K_lo + 5 sigma sqrt(2) + 1 count: 0.377 + 0.910 + 0.141 + 0.010 mm."""
    b = bounds(sc)
    assert b.top_speed_m_s == pytest.approx(0.3769, abs=1e-4)      # flow x1.4, supply x1.05, 6 kN assisting
    assert b.compliance_m == pytest.approx(0.9104e-3, abs=1e-7)    # 2 x 6.01 kN / (K_h at beta x0.5)
    assert b.noise_m == pytest.approx(5 * 0.02e-3 * math.sqrt(2))
    allowed = b.jump_m(DT)
    assert allowed == pytest.approx(1.439e-3, abs=2e-6)
    ic = checks(sc)
    assert ic.check(fb(0.03, 0), 0.0, 0.0) == S.OK
    assert ic.check(fb(0.03 + 0.99 * allowed, 1), 0.0, DT) == S.OK
    ic.reset()
    ic.check(fb(0.03, 0), 0.0, 0.0)
    assert ic.check(fb(0.03 - 1.01 * allowed, 1), 0.0, DT) == S.JUMP
    assert "encoder jump" in ic.describe(S.JUMP) and "1.44 mm" in ic.describe(S.JUMP)


def test_jump_allowance_grows_with_the_device_time_between_samples(sc):
    b = bounds(sc)
    ic = checks(sc)
    ic.check(fb(0.03, 0), 0.0, 0.0)
    # the next sample came 3 periods later (lost frames, or a host stall): 3 periods of travel
    y1 = 0.03 + 0.99 * b.jump_m(3 * DT)
    assert ic.check(fb(y1, 1, device_time_s=3 * DT), 0.0, 3 * DT) == S.OK
    assert ic.check(fb(y1 + 1.01 * b.jump_m(DT), 2, device_time_s=4 * DT), 0.0, 4 * DT) == S.JUMP
    # a device time the host's clock cannot explain widens nothing: a clock fault (the host saw 1 ms)
    for t_dev in (-5.0, 0.0, 0.65536):
        ic.reset()
        ic.check(fb(0.03, 0), 0.0, 0.0)
        assert ic.check(fb(0.03 + 0.36e-3, 1, device_time_s=t_dev), 0.0, DT) == S.CLOCK
    assert "the host's clock explains 5 ms" in ic.describe(S.CLOCK)


def test_stale_feedback_is_judged_by_the_drift_the_held_current_allows(sc):
    """At rest the held current (null + the envelope's 3 mA null error) drifts 46 mm/s at most:
    0.5 mm takes 10.9 ms; at full current the envelope's 2 ms host stall is all there is."""
    b = bounds(sc)
    rest = b.blind_limit_s(0.0)
    assert rest == pytest.approx(10.94e-3, abs=0.01e-3) and b.blind_limit_s(0.02) == pytest.approx(2e-3)
    for u, limit in ((0.0, rest), (0.02, 2e-3), (-0.02, 2e-3)):
        ic = checks(sc)
        assert ic.check(fb(0.03, 0), u, 0.0) == S.OK
        n = math.floor(limit / DT + 1e-9)
        for k in range(1, n + 1):     # no new frame: the loop is blind k periods
            assert ic.check(fb(0.03, 0, age_s=k * DT, fresh=False), u, k * DT) == S.OK, (u, k)
        assert ic.check(fb(0.03, 0, age_s=(n + 1) * DT, fresh=False), u, (n + 1) * DT) == S.STALE_AGE
    assert f"no new frame for {(n + 1):g} ms (limit 2 ms" in ic.describe(S.STALE_AGE)


def test_repeated_sequence_number(sc):
    limit = bounds(sc).blind_limit_s(0.0)
    n = math.floor(limit / DT + 1e-9)
    ic = checks(sc)
    assert ic.check(fb(0.03, 5), 0.0, 0.0) == S.OK
    for k in range(1, n + 1):
        assert ic.check(fb(0.03, 5), 0.0, k * DT) == S.OK
    assert ic.check(fb(0.03, 5), 0.0, (n + 1) * DT) == S.STALE_SEQ
    # a new sequence number ends the blind time
    ic.reset()
    for k in range(3 * n):
        assert ic.check(fb(0.03, 5 + k // n, device_time_s=(k // n) * DT), 0.0, k * DT) == S.OK


@pytest.mark.parametrize("y", [math.nan, math.inf, -math.inf])
def test_non_finite_position(sc, y):
    ic = checks(sc)
    assert ic.check(fb(y, 0), 0.0, 0.0) == S.NON_FINITE


@pytest.mark.parametrize("y_mm, code", [(-0.6, S.OUT_OF_RANGE), (-0.4, S.OK), (75.4, S.OK),
                                        (75.6, S.OUT_OF_RANGE), (1e6, S.OUT_OF_RANGE)])
def test_position_range(sc, y_mm, code):
    assert checks(sc).check(fb(y_mm * 1e-3, 0), 0.0, 0.0) == code


def test_the_frozen_check_cannot_fire_within_the_shipped_envelope(sc):
    """At the set's worst corner (flow x0.6, supply x0.9, leakage x3) the envelope's 4.95 kN
    needs 33 mA to hold: no current within the 20 mA rating moves a loaded piston, so no still
    reading proves a frozen encoder (the runaway bound covers moves: tests/test_safety_physics.py)."""
    b = bounds(sc)
    assert b.hold_current_a == pytest.approx(33.4e-3, abs=0.1e-3) and not b.freeze_possible
    assert b.freeze_speed_m_s(0.02) < 0.0
    ic = checks(sc)
    assert all(ic.check(fb(0.03, k), 0.02, k * DT) == S.OK for k in range(1000))


def _light_load(sc, share: float = 0.42):
    data = cfg_with()
    data["envelope"]["load_share"] = share
    cfg = parse_config(data, "light.yaml")
    b = SafetyBounds.from_config(cfg, DT, sc)
    return b, S.InputChecks(sc, b, cfg.model.stroke_m)


def test_frozen_encoder_when_the_current_guarantees_motion(sc):
    """A rig whose sustained load stays under 3 kN (0.42 of stall): above the 14.6 mA hold
    current the valve moves the piston; the reading must move within the spool lag plus the
    time the current needs to guarantee 3 counts and the noise margin."""
    b, ic = _light_load(sc)
    assert b.hold_current_a == pytest.approx(14.6e-3, abs=0.1e-3) and b.freeze_possible
    v = b.freeze_speed_m_s(0.02)
    window = b.freeze_lag_s + b.freeze_travel_m / v
    n = math.ceil(window / DT - 1e-9)
    assert 20 <= n <= 30
    codes = [ic.check(fb(0.03, k), 0.02, k * DT) for k in range(n + 2)]
    first = codes.index(S.FROZEN)
    assert n - 1 <= first <= n + 1 and set(codes[:first]) == {S.OK}
    assert "frozen" in ic.describe(S.FROZEN) and "hold current 14.6 mA" in ic.describe(S.FROZEN)


def test_frozen_needs_a_current_beyond_the_hold_and_no_motion(sc):
    b, ic = _light_load(sc)
    hold = b.hold_current_a
    # the hold current itself may well not move the piston (the load holds it)
    assert all(ic.check(fb(0.03, k), 0.99 * hold, k * DT) == S.OK for k in range(500))
    # one count of motion now and then restarts the window
    b, ic = _light_load(sc)
    assert all(ic.check(fb(0.03 + (k // 10) * 1e-5, k), 0.02, k * DT) == S.OK for k in range(500))
    # at an end stop the piston cannot move; the soft limits handle the command there
    b, ic = _light_load(sc)
    assert all(ic.check(fb(0.075, k, faults=FAULT_END_STOP), 0.02, k * DT) == S.OK for k in range(500))


def test_device_fault_bits_and_heartbeat(sc):
    ic = checks(sc)
    # an end stop is reported, not a fault (the soft limits handle it) where the reading agrees
    assert ic.check(fb(0.0005, 0, faults=FAULT_END_STOP), 0.0, 0.0) == S.OK
    assert ic.check(fb(0.0005, 1, faults=FAULT_WATCHDOG | FAULT_END_STOP), 0.0, DT) == S.DEVICE_FAULT
    assert ic.describe(S.DEVICE_FAULT) == "DSP reports a fault: watchdog"
    ic.reset()
    assert ic.check(fb(0.03, 0), 0.0, 0.0, heartbeat_age_s=0.3) == S.OK
    assert ic.check(fb(0.03, 1), 0.0, DT, heartbeat_age_s=0.36) == S.HEARTBEAT


def test_an_end_stop_the_reading_contradicts_is_a_frozen_encoder(sc):
    """The device's end-stop flag comes from its own switch or sensor: a reading mid-stroke while
    it is set does not follow the piston (a frozen encoder driven on into the stop, unseen)."""
    ic = checks(sc)
    assert ic.check(fb(0.0374, 0), 0.0, 0.0) == S.OK
    assert ic.check(fb(0.0374, 1, faults=FAULT_END_STOP), 0.02, DT) == S.FROZEN
    assert ic.describe(S.FROZEN).startswith("encoder disagrees with the end stop: the device reports one "
                                            "while the reading is 37.4 mm")
    ic.reset()
    assert ic.check(fb(0.0745, 0, faults=FAULT_END_STOP), 0.0, 0.0) == S.OK    # at the stop


def test_overrun_burst_is_judged_by_the_drift_the_held_current_allows(sc):
    ic = checks(sc)
    # at rest: jitter and even 10 missed periods drift less than the 0.5 mm budget (46 mm/s at most)
    assert [ic.timing(m, 0.0) for m in (2, 2, 0, 4, 0, 10, 0)] == [S.OK] * 7
    assert ic.timing(5, 0.0) == S.OK and ic.timing(6, 0.0) == S.OVERRUN       # consecutive: 11 ms
    assert ic.describe(S.OVERRUN) == ("overrun burst: 11 periods missed, the held current's drift up to "
                                      "0.503 mm (budget 0.5 mm)")
    # at full current (305 mm/s with an assisting load): two missed periods are the host stall the
    # envelope rides through, a third is 0.9 mm
    ic.reset()
    assert ic.timing(2, 0.02) == S.OK and ic.timing(0, 0.02) == S.OK
    assert ic.timing(3, -0.02) == S.OVERRUN


def test_every_code_has_a_name_and_a_cause():
    # The codes the checks return are rtctl.core.fault's (one spelling, the name), each with a cause text.
    from rtctl.core import fault

    codes = [v for k, v in vars(S).items() if k.isupper() and isinstance(v, str)]
    assert len(codes) == len(set(codes)) and set(codes) == set(S.CAUSES)
    assert set(codes) - {fault.OK} <= fault.CODES


# --- the envelope (rtctl/config/envelope.py) ------------------------------------------------

def test_shipped_envelope_in_si():
    env = shipped_config().envelope
    assert (env.load_share, env.load_step_share) == (0.7, 0.85)
    assert env.load_impulse_s == pytest.approx(5e-3) and env.null_bias_error_a == pytest.approx(3e-3)
    assert env.host_stall_s == pytest.approx(2e-3) and env.loop_rate_hz == (250.0, 2000.0)
    assert env.command_speed_m_s == pytest.approx(0.158) and env.command_frequency_hz == 2.0


@pytest.mark.parametrize("change, key, words", [
    ({"null_bias_error_ma": 0.3}, "envelope.null_bias_error_ma", "must cover the uncertainty set's 0.4 mA"),
    ({"null_bias_error_ma": 25.0}, "envelope.null_bias_error_ma", "< the valve's rating 20 mA"),
    ({"load_share": 1.0}, "envelope.load_share", "must be < 1"),
    ({"loop_rate_hz": [2000, 250]}, "envelope.loop_rate_hz", "must be [low, high]"),
    ({"host_stall_ms": -1.0}, "envelope.host_stall_ms", ">= 0"),
])
def test_bad_envelope_values_are_one_line_naming_the_key(change, key, words):
    data = cfg_with()
    data["envelope"].update(change)
    with pytest.raises(ConfigError) as err:
        parse_config(data, "bad.yaml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"bad.yaml: {key}: ") and words in msg


def test_check_config_refuses_a_loop_rate_outside_the_envelope():
    from rtctl.config import check_config

    data = cfg_with()
    data["loop"]["rate_hz"] = 200.0
    with pytest.raises(ConfigError, match=r"loop.rate_hz: 200 Hz lies outside the envelope's 250-2000 Hz"):
        check_config(parse_config(data, "bad.yaml"))
    data["envelope"]["loop_rate_hz"] = [200, 2000]
    check_config(parse_config(data, "ok.yaml"))
    del data["envelope"]                     # absent: the defaults (the shipped values)
    from rtctl.config.envelope import OperatingEnvelope
    assert parse_config(data, "ok.yaml").envelope == OperatingEnvelope()
