"""PID baseline: cross-check with simple-pid, anti-windup, no derivative kick, bumpless reset."""

from __future__ import annotations

import math

import numpy as np
import pytest
import simple_pid

from rtctl.core.params import HydraulicParams
from rtctl.controllers.pid import PID, PIDGains, parse_pid_gains
from rtctl.core.schema import ConfigError, Reader
from rtctl.reference import RefSample

STROKE_M = 0.075
RATED_A = 0.020


def _pid(limit_a: float = RATED_A, tf_s: float = 0.0, kp: float = 2.0, ki: float = 0.5,
         kd: float = 0.1) -> PID:
    return PID(kp, ki, kd, tf_s, STROKE_M, RATED_A, limit_a)


def test_identity():
    assert PID.name == "pid"
    assert PID.term_names == ("pid_p", "pid_i", "pid_d")


def test_matches_simple_pid_on_normalised_signals():
    """Same P and D every cycle; our I at cycle k is simple-pid's at k-1 (integrated after
    the output)."""
    rng = np.random.default_rng(3)
    n = 400
    dts = 1e-3 * (1.0 + 0.2 * rng.uniform(-1, 1, n))      # loop jitter: dt comes from the loop
    t = np.cumsum(dts)
    r = 0.03 + 0.01 * np.sin(2 * math.pi * 0.7 * t)
    y = r - 0.004 * np.sin(2 * math.pi * 1.3 * t + 0.4) + 2e-5 * rng.standard_normal(n)
    ours = _pid(limit_a=2 * RATED_A)
    ref = simple_pid.PID(2.0, 0.5, 0.1, sample_time=None, output_limits=(-2.0, 2.0),
                         starting_output=0.0)
    sample = RefSample()
    i_prev = 0.0
    for k in range(n):
        sample.x_m = float(r[k])
        ref.setpoint = r[k] / STROKE_M
        u_ref = ref(y[k] / STROKE_M, dt=float(dts[k]))
        u = ours.update(sample, float(y[k]), 0.0, float(dts[k])) / RATED_A
        p, i, d = ours.terms()
        sp_p, sp_i, sp_d = ref.components
        assert abs(u_ref) < 2.0                             # neither saturates
        assert p == pytest.approx(sp_p, rel=1e-12, abs=1e-15)
        assert d == pytest.approx(sp_d, rel=1e-9, abs=1e-12)
        assert i == pytest.approx(i_prev, rel=1e-12, abs=1e-15)
        assert u == pytest.approx(p + i + d, rel=1e-12, abs=1e-15)
        i_prev = sp_i
    assert max(abs(i_prev), 1e-12) > 1e-4                  # the integral did something


def test_derivative_filter_first_order_on_ramp():
    """A measurement ramp of slope s gives d = -kd s (1 - exp(-t/Tf)) exactly."""
    tf, dt, kd = 0.01, 1e-3, 0.1
    pid = _pid(tf_s=tf, kd=kd, kp=0.0, ki=0.0, limit_a=10 * RATED_A)
    sample = RefSample(x_m=0.05)
    slope_n = 0.5                                           # stroke fractions per second
    pid.reset(sample, 0.0, 0.0)
    for k in range(1, 60):
        pid.update(sample, slope_n * STROKE_M * k * dt, 0.0, dt)
        d = pid.terms()[2]
        assert d == pytest.approx(-kd * slope_n * (1.0 - math.exp(-k * dt / tf)), rel=1e-9)


def test_no_derivative_kick_on_setpoint_step():
    pid = _pid(limit_a=4 * RATED_A)
    sample = RefSample(x_m=0.02)
    pid.reset(sample, 0.02, 0.0)
    pid.update(sample, 0.02, 0.0, 1e-3)
    sample.x_m = 0.05                                        # set-point step of 30 mm
    u = pid.update(sample, 0.02, 0.0, 1e-3)
    p, i, d = pid.terms()
    assert d == 0.0
    assert p == pytest.approx(2.0 * 0.03 / STROKE_M)
    assert u == pytest.approx((p + i) * RATED_A)
    # a measurement step does act through the derivative
    pid.update(sample, 0.021, 0.0, 1e-3)
    assert pid.terms()[2] == pytest.approx(-0.1 * (0.001 / STROKE_M) / 1e-3)


def test_bumpless_reset():
    pid = _pid()
    sample = RefSample(x_m=0.04)
    pid.reset(sample, 0.03, 0.005)                           # error 10 mm, 5 mA applied
    assert pid.update(sample, 0.03, 0.005, 1e-3) == pytest.approx(0.005, rel=1e-12)
    # the next cycle moves on smoothly: only the integral of one period was added
    u2 = pid.update(sample, 0.03, 0.005, 1e-3)
    assert u2 - 0.005 == pytest.approx(0.5 * (0.01 / STROKE_M) * 1e-3 * RATED_A, rel=1e-9)
    # a seed beyond the limit starts at the limit
    pid.reset(sample, 0.03, 1.0)
    assert pid.update(sample, 0.03, 0.0, 1e-3) == pytest.approx(RATED_A)


def test_integrates_every_call():
    """The loop owns time: every call advances the integral, however short dt is."""
    pid = _pid(kp=0.0, kd=0.0, ki=0.5)
    sample = RefSample(x_m=0.0375)
    pid.reset(sample, 0.0, 0.0)
    for _ in range(100):
        pid.update(sample, 0.0, 0.0, 1e-4)
    assert pid.update(sample, 0.0, 0.0, 1e-4) == pytest.approx(
        100 * 0.5 * 0.5 * 1e-4 * RATED_A, rel=1e-9)


def test_output_limit_and_units():
    pid = _pid(limit_a=0.015)
    sample = RefSample(x_m=0.0075)                           # no reset: starts from zero state
    assert pid.update(sample, 0.0, 0.0, 1e-3) == pytest.approx(2.0 * 0.1 * RATED_A)  # 4 mA
    sample.x_m = 0.075
    assert pid.update(sample, 0.0, 0.0, 1e-3) == pytest.approx(0.015)
    sample.x_m = -0.075
    assert pid.update(sample, 0.0, 0.0, 1e-3) == pytest.approx(-0.015)
    with pytest.raises(ValueError):
        pid.update(sample, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        PID(2.0, -0.5, 0.1, 0.0, STROKE_M, RATED_A, RATED_A)


def _blocked_then_free(controller_step, t_block_s: float = 5.0, t_end_s: float = 8.0) -> float:
    """Closed loop on an integrating plant (speed ~ current, saturating at the rated current),
    held at 0 by a blocked valve until `t_block_s`; returns the overshoot past 30 mm in m."""
    dt, vmax = 1e-3, 0.158
    y, target, peak = 0.0, 0.03, 0.0
    for k in range(int(t_end_s / dt)):
        u = controller_step(target, y, dt)
        if k * dt >= t_block_s:
            y += dt * vmax * max(-1.0, min(1.0, u / RATED_A))
        peak = max(peak, y)
    return peak - target


def test_anti_windup_recovery():
    ki = 2.0
    pid = _pid(ki=ki)
    sample = RefSample()
    pid.reset(sample, 0.0, 0.0)
    seen = []

    def ours(target, y, dt):
        sample.x_m = target
        u = pid.update(sample, y, 0.0, dt)
        seen.append(pid.terms())
        return u

    overshoot = _blocked_then_free(ours)
    p_i_d = np.array(seen[:4999])                              # while blocked
    assert np.max(p_i_d.sum(axis=1)) <= 1.0 + 1e-12           # never asked past the limit
    assert p_i_d[-1, 1] == pytest.approx(1.0 - 2.0 * 0.4, abs=1e-3)  # froze where it saturated

    # the same loop with an integrator that only stops at the output limit (simple-pid style
    # without conditional integration) and with a naive one, to show what the test measures
    def naive(clamp_integral: bool):
        state = {"i": 0.0, "y": None}

        def step(target, y, dt):
            e = (target - y) / STROKE_M
            state["i"] += ki * e * dt
            if clamp_integral:
                state["i"] = max(-1.0, min(1.0, state["i"]))
            d = 0.0 if state["y"] is None else -0.1 * (y - state["y"]) / STROKE_M / dt
            state["y"] = y
            return max(-1.0, min(1.0, 2.0 * e + state["i"] + d)) * RATED_A
        return step

    over_clamped = _blocked_then_free(naive(True))
    over_naive = _blocked_then_free(naive(False))
    assert overshoot < 0.4 * over_clamped
    assert over_clamped < 0.5 * over_naive
    assert overshoot < 0.01


def test_integrator_leaves_saturation_at_once():
    pid = _pid(ki=2.0)
    sample = RefSample(x_m=0.06)
    pid.reset(sample, 0.0, 0.0)
    for _ in range(2000):                                     # 2 s deep in saturation
        pid.update(sample, 0.0, 0.0, 1e-3)
    i_sat = pid.terms()[1]
    sample.x_m = -0.002
    u = pid.update(sample, 0.0, 0.0, 1e-3)                    # error reverses
    assert -RATED_A < u < 0.0                                 # out of saturation immediately
    pid.update(sample, 0.0, 0.0, 1e-3)
    assert pid.terms()[1] < i_sat                             # and the integral unwinds


def test_integral_term_itself_stays_within_the_limit():
    """Even when the derivative holds the output down, the integral never exceeds the limit."""
    pid = _pid(kp=0.0, ki=5.0, kd=1.0)
    sample = RefSample()
    pid.reset(sample, 0.0, 0.0)
    dt, speed = 1e-3, 2.0 * STROKE_M                          # 2 strokes/s: d = -2 (x rated)
    for k in range(1, 1000):
        y = speed * k * dt
        sample.x_m = y + 0.5 * STROKE_M                       # error stays at half a stroke
        pid.update(sample, y, 0.0, dt)
    p, i, d = pid.terms()
    assert d == pytest.approx(-2.0)
    assert i == pytest.approx(1.0)                            # clamped at the limit, not 2.5


def test_gains_from_config_section():
    r = Reader("cfg.yaml", {"kp": 2.0, "ki": 0.5, "kd": 0.1, "derivative_filter_ms": 10.0},
               "controllers.pid")
    g = parse_pid_gains(r)
    assert g == PIDGains(kp=2.0, ki_per_s=0.5, kd_s=0.1, derivative_filter_s=0.01)
    with pytest.raises(ConfigError, match="controllers.pid.kd: must be >= 0"):
        parse_pid_gains(Reader("cfg.yaml", {"kp": 2, "ki": 0.5, "kd": -1,
                                            "derivative_filter_ms": 0}, "controllers.pid"))
    with pytest.raises(ConfigError, match="controllers.pid.kdd: unknown key"):
        parse_pid_gains(Reader("cfg.yaml", {"kp": 2, "ki": 0.5, "kd": 0.1, "kdd": 1,
                                            "derivative_filter_ms": 0}, "controllers.pid"))
    model = HydraulicParams(
        piston_area_m2=7.07e-4, discharge_coeff=0.61, area_gradient_m=1e-3,
        spool_gain_m_per_a=0.02, supply_pressure_pa=1e7, density_kg_m3=901.0,
        total_volume_m3=5.3e-5, mass_kg=3.37, bulk_modulus_pa=7e8, leakage_m5_per_n_s=0.0,
        damping_n_s_per_m=300.0, spring_n_per_m=1000.0, rated_current_a=RATED_A,
        spool_time_constant_s=0.002, stroke_m=STROKE_M)
    pid = PID.from_gains(g, model, 0.015)
    assert (pid.kp, pid.ki_per_s, pid.kd_s, pid.derivative_filter_s) == (2.0, 0.5, 0.1, 0.01)
    assert (pid.stroke_m, pid.rated_current_a, pid.current_limit_a) == (STROKE_M, RATED_A, 0.015)
