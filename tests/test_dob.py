"""Disturbance observer: sign convention, bandwidth, and the coupled observer pair at 1 kHz."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.controllers.dob import ChenDOB
from rtctl.controllers.model import third_order_model
from rtctl.controllers.observer_gains import ObserverGains
from rtctl.controllers.observers import SlidingModeObserver
from rtctl.studies.tuning import coupled_observer_check, exact_zoh
from support.smc import make_params, quantise

DT = 1e-3
GAINS = ObserverGains.levant(3e4, substeps=4)      # the smc-sdob observer, ideal model (no spool lag)


def test_chen_dob_on_an_exact_channel_is_a_first_order_lag_of_d():
    """q' = -f + k_u u + d with q known exactly: d^_k = d (1 - (1 - h kd)^k), whatever f and k_u u."""
    kd, h, d = 40.0, 1e-3, -3000.0
    f, kuu = 250.0, 900.0
    dob = ChenDOB(kd)
    q = 0.2
    dob.reset(0.0, q)
    for k in range(1, 101):
        q_next = q + h * (-f + kuu + d)
        got = dob.step(q, f, kuu, h, q_next)
        q = q_next
        assert got == pytest.approx(d * (1.0 - (1.0 - h * kd) ** k), rel=1e-9, abs=1e-9)


def test_chen_dob_rejects_a_non_positive_bandwidth():
    with pytest.raises(ValueError):
        ChenDOB(0.0)


def _coupled(d_of_t, kd, n_steps):
    """Observer + DOB on the exact-ZOH nominal model, quantised y, a small current swing."""
    m = third_order_model(make_params())
    phi, gam = exact_zoh(m, DT)
    obs = SlidingModeObserver(m, GAINS, ChenDOB(kd))
    x = np.array([0.03, 0.0, 0.0])
    obs.reset(quantise(x[0]))
    t = np.arange(n_steps) * DT
    d_hat = np.zeros(n_steps)
    for k in range(n_steps):
        u = 2e-3 * math.sin(2 * math.pi * 0.5 * t[k])
        x = phi @ x + gam * (m.k_u * u + d_of_t(t[k] + 0.5 * DT))
        obs.step(quantise(float(x[0])), u, DT)
        d_hat[k] = obs.d_hat
    return t + DT, d_hat


def test_constant_disturbance_is_tracked_with_the_configured_bandwidth():
    kd, step, t0 = 20.0, -5000.0, 0.2
    t, d_hat = _coupled(lambda s: step if s >= t0 else 0.0, kd, 900)
    smooth = np.convolve(d_hat, np.ones(5) / 5, mode="same")   # 5 ms: well inside 1/kd = 50 ms
    after = t >= t0
    t63 = t[after][np.argmax(smooth[after] <= 0.632 * step)] - t0
    assert t63 == pytest.approx(1.0 / kd, rel=0.15)
    assert abs(np.mean(d_hat[t >= t0 + 8 / kd]) - step) < 0.03 * abs(step)
    assert np.mean(d_hat[t < t0]) == pytest.approx(0.0, abs=0.05 * abs(step))


def test_slowly_varying_disturbance_follows_the_first_order_response():
    """At omega = kd the estimate is d through kd / (s + kd): 0.707 x, 45 degrees behind."""
    kd, amp = 20.0, 8000.0
    w = kd
    t, d_hat = _coupled(lambda s: -amp * math.sin(w * s), kd, 1500)
    late = t >= 0.5
    expected = -amp / math.sqrt(2.0) * np.sin(w * t - math.pi / 4)
    raw = -amp * np.sin(w * t)
    err_filtered = np.sqrt(np.mean((d_hat[late] - expected[late]) ** 2))
    err_raw = np.sqrt(np.mean((d_hat[late] - raw[late]) ** 2))
    assert err_filtered < 0.2 * np.sqrt(np.mean((raw[late] - expected[late]) ** 2))
    assert err_raw > 3.0 * err_filtered


def test_coupled_pair_is_stable_at_the_loop_rate_for_the_configured_bandwidth():
    m = third_order_model(make_params())
    ok = coupled_observer_check(m, GAINS, 30.0, DT)
    assert ok.stable and ok.accurate
    assert ok.d_err_rms_m_s3 < 0.1 * 7500.0               # max |d| = 5000 + 2500


def test_coupled_pair_check_flags_a_dob_too_fast_for_the_observer():
    """The DOB integrates kd * z3 into the observer's model: kd = 300 rad/s against L = 3e4
    m/s^3 at 1 kHz runs the pair off its sliding mode."""
    m = third_order_model(make_params())
    bad = coupled_observer_check(m, GAINS, 300.0, DT)
    assert not bad.stable
    assert coupled_observer_check(m, GAINS, 100.0, DT).stable   # the margin of kd = 30: x3
