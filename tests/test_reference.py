"""Reference generators: end values, continuity, exact derivatives, peak speeds, the prefilter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from rtctl.reference import (
    PREFILTER_PEAK_SPEED, Chirp, CsvProfile, FourthOrderPrefilter, MinSnapStep, PrefilterStep,
    RefSample, Reference, Setpoints, Sine, min_snap_duration_s, prefilter_omega_for_speed,
)


def _run(ref: Reference, t: np.ndarray) -> np.ndarray:
    """Rows (x, v, a, j) of `ref` sampled at the times `t`, in order."""
    out = RefSample()
    rows = np.empty((t.size, 4))
    for k, tk in enumerate(t):
        ref.sample(float(tk), out)
        rows[k] = (out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3)
    return rows


def _check_derivatives(t: np.ndarray, rows: np.ndarray, rel: float = 1e-3) -> None:
    """Each derivative against the numerical difference of the quantity below it."""
    for i in range(3):
        num = np.gradient(rows[:, i], t)
        scale = np.max(np.abs(rows[:, i + 1]))
        assert scale > 0.0
        assert np.max(np.abs(num[1:-1] - rows[1:-1, i + 1])) <= rel * scale, f"derivative {i + 1}"
    # and the velocity against the position itself over a longer lag
    h = t[1] - t[0]
    x = rows[:, 0]
    v_num = (x[2:] - x[:-2]) / (2 * h)
    assert np.max(np.abs(v_num - rows[1:-1, 1])) <= rel * np.max(np.abs(rows[:, 1]))


def _check_continuity(rows: np.ndarray, h: float) -> None:
    """No jumps: each quantity changes per step by no more than its derivative allows."""
    for i in range(3):
        bound = 1.5 * h * np.max(np.abs(rows[:, i + 1])) + 1e-15
        assert np.max(np.abs(np.diff(rows[:, i]))) <= bound, f"jump in derivative {i}"


def test_min_snap_end_values_and_peak_speed():
    x0, x1, t0, T = 0.01, 0.0475, 0.5, 0.6
    ref = MinSnapStep(x0, x1, t0, T)
    out = RefSample()
    for t, x in ((0.0, x0), (t0, x0), (t0 + T, x1), (t0 + T + 1.0, x1)):
        ref.sample(t, out)
        assert out.x_m == pytest.approx(x, abs=1e-15)
        assert (out.v_m_s, out.a_m_s2, out.j_m_s3) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    ref.sample(t0 + T / 2, out)
    assert out.x_m == pytest.approx((x0 + x1) / 2)
    assert out.v_m_s == pytest.approx(35.0 / 16.0 * (x1 - x0) / T)
    assert ref.peak_speed_m_s == pytest.approx(out.v_m_s)
    t = np.arange(0.0, 1.5, 1e-4)
    rows = _run(ref, t)
    assert np.max(rows[:, 1]) == pytest.approx(out.v_m_s, rel=1e-6)
    assert np.all(np.diff(rows[:, 0]) >= 0.0)      # monotone move


def test_min_snap_derivatives_and_continuity():
    ref = MinSnapStep(0.05, 0.0125, 0.2, 0.4)      # downward
    t = np.arange(0.0, 1.0, 1e-5)
    rows = _run(ref, t)
    _check_derivatives(t, rows)
    _check_continuity(rows, 1e-5)


def test_min_snap_for_peak_speed():
    v = 0.158
    assert min_snap_duration_s(-0.0375, v) == pytest.approx(35 / 16 * 0.0375 / v)
    ref = MinSnapStep.for_peak_speed(0.0, 0.0375, 0.0, v)
    assert ref.peak_speed_m_s == pytest.approx(v)
    with pytest.raises(ValueError):
        min_snap_duration_s(0.01, 0.0)


def test_prefilter_transition_matrix_is_exact():
    for w, h in ((18.8, 1e-3), (300.0, 1e-3), (5.0, 0.01)):
        f = FourthOrderPrefilter(w, h)
        a = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
                      [-w ** 4, -4 * w ** 3, -6 * w ** 2, -4 * w]], dtype=float)
        expected = scipy.linalg.expm(a * h)
        np.testing.assert_allclose(np.array(f.phi).reshape(4, 4), expected, rtol=1e-9,
                                   atol=1e-12 * np.max(np.abs(expected)))


def _analytic_step(t: np.ndarray, w: float) -> np.ndarray:
    """Unit step response of w^4/(s+w)^4 and its first three derivatives."""
    tt = np.maximum(t, 0.0)
    e = np.exp(-w * tt)
    wt = w * tt
    x = 1.0 - e * (1.0 + wt + wt ** 2 / 2 + wt ** 3 / 6)
    c = w ** 4 / 6 * e
    v = c * tt ** 3
    a = c * (3 * tt ** 2 - w * tt ** 3)
    j = c * (6 * tt - 6 * w * tt ** 2 + w ** 2 * tt ** 3)
    return np.stack([x, v, a, j], axis=1)


def test_prefilter_step_matches_analytic_response():
    x0, x1, t0, w, h = 0.01, 0.0475, 0.3, 18.8, 1e-3
    ref = PrefilterStep(x0, x1, t0, w, h)
    t = t0 + h * np.arange(-100, 2000)
    rows = _run(ref, t)
    expected = _analytic_step(t - t0, w) * (x1 - x0)
    expected[:, 0] += x0
    for i in range(4):
        scale = np.max(np.abs(expected[:, i]))
        np.testing.assert_allclose(rows[:, i], expected[:, i], atol=1e-9 * scale)
    assert np.max(rows[:, 1]) == pytest.approx(PREFILTER_PEAK_SPEED * w * (x1 - x0), rel=1e-4)
    assert PREFILTER_PEAK_SPEED == pytest.approx(0.224, abs=5e-4)


def test_prefilter_skip_ahead_and_rewind():
    ref = PrefilterStep(0.0, 0.0375, 0.0, 18.8, 1e-3)
    t = 1e-3 * np.arange(0, 600)
    dense = _run(ref, t)
    ref.reset()
    sparse = _run(ref, t[::7])                      # missed periods are caught up
    np.testing.assert_allclose(sparse, dense[::7], rtol=0, atol=1e-15)
    again = _run(ref, t[:50])                       # time going backwards rewinds
    np.testing.assert_allclose(again, dense[:50], rtol=0, atol=1e-15)


def test_prefilter_omega_for_speed():
    w = prefilter_omega_for_speed(0.0375, 0.158)
    assert w == pytest.approx(18.8, abs=0.05)        # docs/model.md section 4
    ref = PrefilterStep.for_peak_speed(0.0, 0.0375, 0.0, 0.158, 1e-3)
    assert ref.peak_speed_m_s == pytest.approx(0.158)
    rows = _run(ref, 1e-3 * np.arange(0, 1000))
    assert np.max(rows[:, 1]) <= 0.158 * (1 + 1e-9)
    assert np.max(rows[:, 1]) == pytest.approx(0.158, rel=1e-4)


def test_sine_smooth_start_and_exact_derivatives():
    c, amp, f, t0, ramp = 0.0375, 0.02, 0.5, 0.2, 1.0
    ref = Sine(c, amp, f, t0, ramp)
    h = 1e-5
    t = np.arange(0.0, 3.5, h)
    rows = _run(ref, t)
    _check_derivatives(t, rows)
    _check_continuity(rows, h)
    before = t <= t0
    assert np.all(rows[before, 0] == c) and np.all(rows[before, 1:] == 0.0)
    after = t >= t0 + ramp
    w = 2 * math.pi * f
    np.testing.assert_allclose(rows[after, 0], c + amp * np.sin(w * (t[after] - t0)), atol=1e-15)
    np.testing.assert_allclose(rows[after, 3], -amp * w ** 3 * np.cos(w * (t[after] - t0)),
                               atol=1e-12)


def test_chirp_sweeps_its_frequency_with_exact_derivatives():
    """0.5 -> 3 Hz over 2 s, then on at 3 Hz: exact derivatives during the sweep and after it
    (at its end the acceleration steps by A dw/T cos(phi), the sweep rate ending)."""
    c, amp, t0, ramp = 0.0375, 0.01, 0.2, 0.5
    ref = Chirp(c, amp, 0.5, 3.0, 2.0, t0, ramp)
    h = 1e-5
    for t in (np.arange(0.0, t0 + 2.0, h), np.arange(t0 + 2.0 + h, 3.5, h)):
        rows = _run(ref, t)
        _check_derivatives(t, rows)
        _check_continuity(rows, h)
    t = np.arange(0.0, 3.5, h)
    rows = _run(ref, t)
    late = t >= t0 + 2.0
    w1 = 2 * math.pi * 3.0
    np.testing.assert_allclose(np.max(np.abs(rows[late, 1])), amp * w1, rtol=1e-3)   # at the end frequency
    with pytest.raises(ValueError):
        Chirp(c, amp, 0.0, 3.0, 2.0, t0, ramp)


def test_sine_without_ramp_jumps_in_speed():
    ref = Sine(0.0, 0.01, 1.0, 0.0, 0.0)
    out = RefSample()
    ref.sample(1e-9, out)
    assert out.v_m_s == pytest.approx(0.01 * 2 * math.pi, rel=1e-6)   # the jump a ramp avoids
    ramped = Sine(0.0, 0.01, 1.0, 0.0, 0.5)
    ramped.sample(1e-9, out)
    assert abs(out.v_m_s) < 1e-12


def test_setpoints_segments():
    times, pos, T = [0.0, 1.0, 2.5, 3.0], [0.01, 0.05, 0.02, 0.02], 0.4
    ref = Setpoints(times, pos, T)
    h = 1e-5
    t = np.arange(0.0, 4.0, h)
    rows = _run(ref, t)
    _check_derivatives(t, rows)
    _check_continuity(rows, h)
    out = RefSample()
    for tq, x in ((0.5, 0.01), (1.0, 0.01), (1.0 + T, 0.05), (2.4, 0.05), (2.5 + T, 0.02),
                  (3.9, 0.02)):
        ref.sample(tq, out)
        assert out.x_m == pytest.approx(x, abs=1e-15)
    ref.sample(1.0 + T / 2, out)
    assert out.v_m_s == pytest.approx(35 / 16 * 0.04 / T)
    assert ref.peak_speed_m_s == pytest.approx(35 / 16 * 0.04 / T)
    ref.sample(0.5, out)                             # random access backwards works too
    assert out.x_m == pytest.approx(0.01)
    with pytest.raises(ValueError):
        Setpoints([0.0, 0.3], [0.0, 0.01], 0.4)     # moves would overlap


def _ramp_response(t: np.ndarray, w: float) -> np.ndarray:
    """Unit ramp response of w^4/(s+w)^4 (zero for t <= 0)."""
    tt = np.maximum(t, 0.0)
    wt = w * tt
    e = np.exp(-wt)
    partial = np.zeros_like(tt)
    term = np.ones_like(tt)
    s = np.zeros_like(tt)
    for k in range(4):
        if k:
            term = term * wt / k
        s = s + term
        partial = partial + s
    return tt - 4.0 / w + e * partial / w


def test_csv_profile_matches_analytic_ramp_response(tmp_path):
    p = tmp_path / "ramp.csv"
    p.write_text("# a ramp and hold\ntime_s,position_mm\n0.0,10\n1.0,30\n2.0,30\n")
    w, h, t0 = 18.8, 1e-3, 0.5
    ref = CsvProfile(p, w, h, t0_s=t0)
    assert ref.end_time_s == pytest.approx(2.5)
    t = t0 + h * np.arange(-10, 3000)
    rows = _run(ref, t)
    rho = 0.02
    x_expected = 0.01 + rho * (_ramp_response(t - t0, w) - _ramp_response(t - t0 - 1.0, w))
    np.testing.assert_allclose(rows[:, 0], x_expected, atol=1e-12)
    assert rows[-1, 0] == pytest.approx(0.03, abs=1e-9)
    th = np.arange(0.0, 3.0, 1e-4)
    fine = CsvProfile(p, w, 1e-4)
    _check_derivatives(th, _run(fine, th), rel=2e-3)


def test_csv_profile_metres_header(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("time_s,position_m\n0,0.02\n1,0.02\n")
    ref = CsvProfile(p, 10.0, 1e-3)
    out = RefSample()
    ref.sample(0.5, out)
    assert out.x_m == pytest.approx(0.02)


@pytest.mark.parametrize("text,line", [
    ("", 1),
    ("time,position\n0,1\n1,2\n", 1),
    ("time_s,position_mm\n0,1\n0.5,abc\n", 3),
    ("time_s,position_mm\n0,1\n1,2,3\n", 3),
    ("time_s,position_mm\n0,1\n1,2\n1,3\n", 4),
    ("time_s,position_mm\n0,1\nnan,2\n", 3),
    ("time_s,position_mm\n0,1\n", 2),
])
def test_csv_profile_bad_file(tmp_path, text, line):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError) as exc:
        CsvProfile(p, 10.0, 1e-3)
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line}:")
    assert "\n" not in msg


def test_csv_profile_binary_file(tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"time_s,position_mm\n0,1\n\xff\xfe\x00\n")
    with pytest.raises(ValueError) as exc:
        CsvProfile(p, 10.0, 1e-3)
    assert str(p) in str(exc.value)


def test_raw_step_jumps_with_zero_derivatives_and_the_step_raw_scenario_uses_it():
    from rtctl.reference import RawStep
    from rtctl.reference.scenario import load_scenario, make_reference

    ref, out = RawStep(0.01875, 0.05625, 0.2), RefSample()
    ref.sample(0.2 - 1e-9, out)
    assert (out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3) == (0.01875, 0.0, 0.0, 0.0)
    ref.sample(0.2, out)
    assert (out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3) == (0.05625, 0.0, 0.0, 0.0)
    sc = load_scenario("step-raw", 0.075)
    assert sc.step is not None and sc.step.target_m - sc.step.y0_m == pytest.approx(0.0375)
    assert isinstance(make_reference(sc.reference, 1e-3), RawStep)
