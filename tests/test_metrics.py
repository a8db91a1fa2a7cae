"""Metrics against hand-computed responses and against python-control's step_info."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from rtctl.studies.metrics import StepMetrics, TrackingMetrics, report, step_metrics, tracking_metrics


def _first_order(tau: float, t_end: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, t_end + dt / 2, dt)
    return t, 1.0 - np.exp(-t / tau)


def _second_order(zeta: float, wn: float, t_end: float, dt: float):
    t = np.arange(0.0, t_end + dt / 2, dt)
    resp = control.step_response(control.tf([wn * wn], [1.0, 2 * zeta * wn, wn * wn]), T=t)
    return t, np.squeeze(resp.outputs)


def test_ramp_hand_computed():
    dt, res = 1e-3, 1e-4
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    y = np.minimum(t, 1.0)                  # unit ramp reaching the target at 1 s
    r = np.ones_like(t)                     # raw step reference
    u = np.zeros_like(t)
    m = step_metrics(t, y, r, u, t_step_s=0.0, y0_m=0.0, target_m=1.0, resolution_m=res)
    assert m.rise_time_s == pytest.approx(1.0 - res, abs=1e-9)
    assert m.rise_time_10_90_s == pytest.approx(0.8, abs=1e-9)
    assert m.time_to_98_s == pytest.approx(0.98, abs=1e-9)
    assert m.settling_time_s == pytest.approx(0.98, abs=1e-9)
    assert m.overshoot_m == 0.0
    assert m.steady_state_error_m == pytest.approx(0.0, abs=1e-12)
    assert m.iae_m_s == pytest.approx(0.5, abs=1e-9)          # int_0^1 (1 - t) dt
    assert m.ise_m2_s == pytest.approx(1.0 / 3.0, abs=1e-6)   # int_0^1 (1 - t)^2 dt
    assert m.itae_m_s2 == pytest.approx(1.0 / 6.0, abs=1e-6)  # int_0^1 t (1 - t) dt
    assert m.max_abs_error_m == pytest.approx(1.0)


def test_first_order_analytic_times():
    tau = 0.1
    t, y = _first_order(tau, 2.0, 1e-4)
    kw = dict(t_step_s=0.0, y0_m=0.0, target_m=1.0)
    m = step_metrics(t, y, np.ones_like(t), np.zeros_like(t), resolution_m=1e-5, **kw)
    assert m.rise_time_10_90_s == pytest.approx(math.log(9.0) * tau, rel=1e-5)
    assert m.time_to_98_s == pytest.approx(math.log(50.0) * tau, rel=1e-5)
    assert m.settling_time_s == pytest.approx(math.log(50.0) * tau, rel=1e-5)
    assert m.rise_time_s == pytest.approx(math.log(1e5) * tau, rel=1e-5)  # y_n = 1 - 1e-5
    assert m.overshoot_m == 0.0
    # a monotone approach never reaches exactly 100 %: the paper's rise time is undefined
    m0 = step_metrics(t, y, np.ones_like(t), np.zeros_like(t), resolution_m=0.0, **kw)
    assert math.isnan(m0.rise_time_s)


def test_offset_and_downward_step_scale():
    """A downward step from y0 != 0 gives the same times and overshoot scaled by the step size."""
    t, yn = _second_order(0.4, 8.0, 3.0, 1e-3)
    y0, target = 0.05, 0.02
    y = y0 + (target - y0) * yn
    ref = step_metrics(t, yn, np.ones_like(t), np.zeros_like(t), t_step_s=0.0, y0_m=0.0,
                       target_m=1.0, resolution_m=1e-4 / 0.03)
    m = step_metrics(t, y, np.full_like(t, target), np.zeros_like(t), t_step_s=0.0, y0_m=y0,
                     target_m=target, resolution_m=1e-4)
    for name in ("rise_time_s", "rise_time_10_90_s", "time_to_98_s", "settling_time_s"):
        assert getattr(m, name) == pytest.approx(getattr(ref, name), rel=1e-9)
    assert m.overshoot_m == pytest.approx(0.03 * ref.overshoot_m, rel=1e-9)
    assert m.overshoot_m > 0.0


def test_second_order_overshoot_and_first_reach():
    zeta, wn = 0.5, 10.0
    t, y = _second_order(zeta, wn, 3.0, 1e-4)
    m = step_metrics(t, y, np.ones_like(t), np.zeros_like(t), t_step_s=0.0, y0_m=0.0,
                     target_m=1.0, resolution_m=0.0)
    wd = wn * math.sqrt(1 - zeta ** 2)
    assert m.overshoot_m == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)),
                                          rel=1e-4)
    assert m.rise_time_s == pytest.approx((math.pi - math.acos(zeta)) / wd, abs=1e-6)
    assert m.rise_time_s < m.settling_time_s


@pytest.mark.parametrize("case", ["first", "second"])
def test_against_python_control_step_info(case):
    dt = 1e-4
    t, y = _first_order(0.2, 3.0, dt) if case == "first" else _second_order(0.3, 6.0, 4.0, dt)
    info = control.step_info(y, T=t, yfinal=1.0)
    m = step_metrics(t, y, np.ones_like(t), np.zeros_like(t), t_step_s=0.0, y0_m=0.0,
                     target_m=1.0, resolution_m=0.0)
    # step_info takes the first sample at/over each threshold; we interpolate: <= 1 sample apart
    assert abs(m.rise_time_10_90_s - info["RiseTime"]) <= 2 * dt
    assert abs(m.settling_time_s - info["SettlingTime"]) <= dt
    assert m.overshoot_m * 100.0 == pytest.approx(info["Overshoot"], abs=1e-3)


def test_step_time_offset_and_effort():
    """Samples before the step are ignored; times count from the step."""
    dt = 1e-3
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    t_step = 0.5
    tau = 0.05
    y = np.where(t >= t_step, 1.0 - np.exp(-(t - t_step) / tau), 0.0)
    u = np.zeros_like(t)
    u[:10] = 9.0                       # before the step: must not count
    k = int(round(0.6 / dt))
    u[k:k + 3] = [0.01, -0.01, 0.01]   # 0 -> .01 -> -.01 -> .01 -> 0
    m = step_metrics(t, y, np.where(t >= t_step, 1.0, 0.0), u, t_step_s=t_step, y0_m=0.0,
                     target_m=1.0, resolution_m=1e-6)
    assert m.time_to_98_s == pytest.approx(math.log(50.0) * tau, rel=1e-3)
    assert m.max_current_a == pytest.approx(0.01)
    assert m.sum_abs_du_a == pytest.approx(0.01 + 0.02 + 0.02 + 0.01)


def test_steady_state_error_and_unsettled():
    dt = 1e-3
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    y = np.minimum(t, 0.99)                 # settles 1 % short of the target
    r, u = np.ones_like(t), np.zeros_like(t)
    m = step_metrics(t, y, r, u, t_step_s=0.0, y0_m=0.0, target_m=1.0, resolution_m=1e-3)
    assert m.steady_state_error_m == pytest.approx(0.01, abs=1e-12)
    assert math.isnan(m.rise_time_s)        # never within one count of the target
    assert m.settling_time_s == pytest.approx(0.98, abs=1e-9)
    # 5 % short ends outside the 2 % band: not settled
    y5 = np.minimum(t, 0.95)
    m5 = step_metrics(t, y5, r, u, t_step_s=0.0, y0_m=0.0, target_m=1.0, resolution_m=1e-3)
    assert math.isnan(m5.settling_time_s)
    assert math.isnan(m5.time_to_98_s)
    assert m5.steady_state_error_m == pytest.approx(0.05, abs=1e-12)


def test_tracking_metrics_sine_error():
    dt, amp, f = 1e-4, 0.002, 2.0
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    r = 0.03 + 0.01 * np.sin(t)
    y = r - amp * np.sin(2 * math.pi * f * t)
    u = np.where(t < 1.0, 0.5, 0.005) * np.sign(np.sin(2 * math.pi * t))
    m = tracking_metrics(t, y, r, u, t_from_s=1.0)   # 4 whole periods from 1 s
    assert m.max_abs_error_m == pytest.approx(amp, rel=1e-6)
    assert m.rms_error_m == pytest.approx(amp / math.sqrt(2), rel=1e-6)
    assert m.iae_m_s == pytest.approx(2.0 * 2 * amp / math.pi, rel=1e-6)
    assert m.ise_m2_s == pytest.approx(amp ** 2 / 2 * 2.0, rel=1e-6)
    assert m.max_current_a == pytest.approx(0.005)
    assert m.sum_abs_du_a == pytest.approx(4 * 0.01, rel=1e-9)   # one full swing per half period


def test_report_units_and_json_safety():
    nan = math.nan
    sm = StepMetrics(rise_time_s=nan, rise_time_10_90_s=0.5, time_to_98_s=0.9,
                     settling_time_s=1.1, overshoot_m=0.002, steady_state_error_m=3e-4,
                     iae_m_s=0.01, ise_m2_s=2e-6, itae_m_s2=0.004, max_abs_error_m=0.0375,
                     max_current_a=0.02, sum_abs_du_a=0.5)
    d = report(sm)
    assert set(d) == {"rise_time_s", "rise_time_10_90_s", "time_to_98_s", "settling_time_s",
                      "overshoot_mm", "steady_state_error_mm", "max_abs_error_mm", "iae_mm_s",
                      "ise_mm2_s", "itae_mm_s2", "max_current_ma", "sum_abs_du_ma"}
    assert d["rise_time_s"] is None
    assert d["overshoot_mm"] == pytest.approx(2.0)
    assert d["steady_state_error_mm"] == pytest.approx(0.3)
    assert d["ise_mm2_s"] == pytest.approx(2.0)
    assert d["itae_mm_s2"] == pytest.approx(4.0)
    assert d["max_current_ma"] == pytest.approx(20.0)
    assert d["sum_abs_du_ma"] == pytest.approx(500.0)
    json.dumps(d, allow_nan=False)
    tm = TrackingMetrics(max_abs_error_m=0.0145, rms_error_m=0.005, iae_m_s=0.1,
                         ise_m2_s=1e-5, max_current_a=0.01, sum_abs_du_a=0.2)
    dt = report(tm)
    assert set(dt) == {"max_abs_error_mm", "rms_error_mm", "iae_mm_s", "ise_mm2_s",
                       "max_current_ma", "sum_abs_du_ma"}
    assert dt["max_abs_error_mm"] == pytest.approx(14.5)
    assert dt["ise_mm2_s"] == pytest.approx(10.0)


def test_bad_input_raises():
    t = np.linspace(0.0, 1.0, 11)
    z = np.zeros_like(t)
    with pytest.raises(ValueError):
        step_metrics(t, z, z, z, t_step_s=0.0, y0_m=0.01, target_m=0.01, resolution_m=1e-5)
    with pytest.raises(ValueError):
        step_metrics(t, z[:-1], z, z, t_step_s=0.0, y0_m=0.0, target_m=0.01, resolution_m=1e-5)
    with pytest.raises(ValueError):
        tracking_metrics(t, z, z, z, t_from_s=1.0)    # a single sample in the window
    with pytest.raises(ValueError):
        tracking_metrics(t[::-1], z, z, z)


def test_steady_state_error_averages_the_final_window():
    dt = 1e-3
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    ripple = 0.004 * np.sin(2 * math.pi * 10.0 * t + 0.3)      # whole periods in any 0.1 s
    y = np.minimum(t, 0.99) + np.where(t > 2.0, ripple, 0.0)
    y[t > 2.8] += 0.002                                         # last 0.2 s sits higher
    kw = dict(t_step_s=0.0, y0_m=0.0, target_m=1.0, resolution_m=1e-3)
    r, u = np.ones_like(t), np.zeros_like(t)
    m = step_metrics(t, y, r, u, **kw)                          # default window 0.5 s
    expected = 1.0 - np.mean(y[t >= 2.5 - 1e-9])
    assert m.steady_state_error_m == pytest.approx(expected, rel=1e-12)
    assert m.steady_state_error_m == pytest.approx(0.01 - 0.002 * 0.2 / 0.5, abs=2e-4)
    m2 = step_metrics(t, y, r, u, final_window_s=0.2, **kw)
    assert m2.steady_state_error_m == pytest.approx(0.008, abs=2e-4)


# --- final-window figures (metrics.final_window_metrics) ---------------------------------------

def test_a_limit_cycle_shows_in_the_final_window_but_not_in_the_steady_state_error():
    """A symmetric +-2.7 mm cycle about the target averages to ~0 (the old SSE) but its RMS,
    peak-to-peak and the settled flag tell."""
    from rtctl.studies.metrics import final_window_metrics

    dt = 1e-3
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    target = 0.05625
    y = np.where(t < 1.0, 0.01875 + (target - 0.01875) * t, target) + np.where(
        t > 1.0, 0.0027 * np.sin(2 * math.pi * 5.0 * t), 0.0)
    r, u = np.full_like(t, target), np.where(t > 1.0, 0.02 * np.sign(np.sin(2 * math.pi * 5.0 * t)), 0.0)
    kw = dict(y0_m=0.01875, target_m=target)
    sm = step_metrics(t, y, r, u, t_step_s=0.0, resolution_m=1e-5, final_window_s=1.0, **kw)
    assert sm.steady_state_error_m < 1e-5
    fw = final_window_metrics(t, y, r, u, t_from_s=0.0, final_window_s=1.0, current_limit_a=0.02,
                              resolution_m=1e-5, **kw)
    assert fw.final_rms_error_m == pytest.approx(0.0027 / math.sqrt(2), rel=1e-3)
    assert fw.final_p2p_error_m == pytest.approx(2 * 0.0027, rel=1e-3)
    assert fw.settled is False
    assert fw.current_limit_fraction == pytest.approx(2.0 / 3.0, abs=2e-3)


def test_settled_band_is_counts_plus_a_fraction_of_the_step():
    from rtctl.studies.metrics import SETTLE_COUNTS, SETTLE_FRACTION, final_window_metrics, settle_band_m

    res, step = 1e-5, 0.0375
    band = settle_band_m(res, step)
    assert band == pytest.approx(SETTLE_COUNTS * res + SETTLE_FRACTION * step)
    t = np.arange(0.0, 2.0005, 1e-3)
    r, u = np.full_like(t, step), np.zeros_like(t)
    for offset, settled in ((0.99 * band, True), (1.01 * band, False)):
        y = np.minimum(t / 0.5, 1.0) * step - offset * (t > 0.5)
        fw = final_window_metrics(t, y, r, u, t_from_s=0.0, final_window_s=0.5, current_limit_a=0.02,
                                  resolution_m=res, y0_m=0.0, target_m=step)
        assert fw.settled is settled and fw.settle_band_m == pytest.approx(band)
    # a tracking run has no settled flag
    fw = final_window_metrics(t, r, r, u, t_from_s=0.0, final_window_s=0.5, current_limit_a=0.02,
                              resolution_m=res)
    assert fw.settled is None and math.isnan(fw.reference_rise_time_s)
    d = report(fw)
    assert d["settled"] is None and d["settle_band_mm"] is None and d["final_rms_error_mm"] == 0.0
    json.dumps(d, allow_nan=False)


def test_reference_rise_time_uses_the_controllers_rule():
    from rtctl.studies.metrics import final_window_metrics

    t = np.arange(0.0, 2.0005, 1e-3)
    r = np.minimum(t / 0.5, 1.0)             # a ramp reaching the target at 0.5 s
    fw = final_window_metrics(t, r, r, np.zeros_like(t), t_from_s=0.0, final_window_s=0.5,
                              current_limit_a=1.0, resolution_m=1e-3, y0_m=0.0, target_m=1.0)
    assert fw.reference_rise_time_s == pytest.approx(0.5 * (1.0 - 1e-3), abs=1e-9)
    assert fw.current_limit_fraction == 0.0
