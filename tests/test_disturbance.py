"""Disturbance generator (hil/plant/disturbance.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.hil.plant.disturbance import Disturbance
from rtctl.core.params import DisturbanceParams

DT = 1e-3


def series(d: Disturbance, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Force and rate at t = k*DT, k = 0..n-1."""
    f = np.empty(n)
    r = np.empty(n)
    for k in range(n):
        f[k] = d.force_n(k * DT)
        r[k] = d.rate_n_s
    return f, r


def turbulent(rms: float = 20.0, bw: float = 5.0, seed: int = 3) -> Disturbance:
    return Disturbance(DisturbanceParams(turbulence_rms_n=rms, turbulence_bandwidth_hz=bw,
                                         seed=seed), DT)


def test_deterministic_per_seed_and_reset() -> None:
    a, _ = series(turbulent(seed=11), 2000)
    d = turbulent(seed=11)
    b, _ = series(d, 2000)
    assert np.array_equal(a, b)
    d.reset()
    c, _ = series(d, 2000)
    assert np.array_equal(a, c)
    other, _ = series(turbulent(seed=12), 2000)
    assert np.max(np.abs(other - a)) > 1.0


def test_constant_plus_sine_and_its_rate() -> None:
    p = DisturbanceParams(constant_n=40.0, sine_amplitude_n=15.0, sine_frequency_hz=0.7)
    d = Disturbance(p, DT)
    w = 2.0 * math.pi * 0.7
    for k in range(0, 3000, 37):
        t = k * DT
        assert d.force_n(t) == pytest.approx(40.0 + 15.0 * math.sin(w * t), abs=1e-12)
        assert d.rate_n_s == pytest.approx(15.0 * w * math.cos(w * t), abs=1e-12)


def test_force_step() -> None:
    d = Disturbance(DisturbanceParams(constant_n=10.0, step_n=-25.0, step_time_s=0.5), DT)
    f, r = series(d, 1000)
    assert np.all(f[:500] == 10.0)
    assert np.all(f[500:] == -15.0)
    assert np.all(r == 0.0)



def test_force_impulse_is_a_step_that_ends() -> None:
    """A load strike (configs/scenarios/load-impulse.yaml): 6 kN from 1 s for 5 ms, then gone."""
    d = Disturbance(DisturbanceParams(constant_n=150.0, step_n=6000.0, step_time_s=1.0, step_duration_s=0.005), DT)
    f = np.array([d.force_n(k * DT) for k in range(1100)])
    assert np.all(f[:1000] == 150.0) and np.all(f[1000:1005] == 6150.0) and np.all(f[1005:] == 150.0)

@pytest.mark.parametrize("bw", [5.0, 20.0])
def test_turbulence_rms_and_bandwidth(bw: float) -> None:
    signal = pytest.importorskip("scipy.signal")
    optimize = pytest.importorskip("scipy.optimize")
    f, r = series(turbulent(rms=20.0, bw=bw), 200_000)      # 200 s
    assert np.std(f) == pytest.approx(20.0, rel=0.06)
    assert abs(np.mean(f)) < 2.0
    nperseg = 2 ** round(math.log2(20.0 / (bw * DT)))          # ~bw/20 resolution
    freqs, psd = signal.welch(f, fs=1.0 / DT, nperseg=nperseg)
    band = (freqs > 0.0) & (freqs < 4.0 * bw)
    (_, f_c), _ = optimize.curve_fit(
        lambda fr, ls0, fc: ls0 - np.log1p((fr / fc) ** 4),
        freqs[band], np.log(psd[band]), p0=(math.log(psd[1]), 0.7 * bw))
    assert f_c == pytest.approx(bw, rel=0.08)                 # -3 dB frequency
    low = np.mean(psd[(freqs > 0.0) & (freqs <= bw / 4.0)])
    # Second-order roll-off: a decade above the bandwidth the PSD is down ~40 dB.
    high = np.mean(psd[(freqs > 9.0 * bw) & (freqs < 11.0 * bw)])
    assert high / low < 3e-4
    # Butterworth (zeta = 1/sqrt 2): half the low-frequency level at the bandwidth, no peak.
    at_bw = np.mean(psd[(freqs >= 0.9 * bw) & (freqs <= 1.1 * bw)])
    assert at_bw / low == pytest.approx(0.5, abs=0.1)
    # The derivative channel is consistent: std(F') = 2 pi bw std(F) for this filter.
    assert np.std(r) / np.std(f) == pytest.approx(2.0 * math.pi * bw, rel=0.08)


def test_rms_exact_even_with_few_samples_per_correlation_time() -> None:
    """Exact discretisation: the RMS is right even at 200 Hz bandwidth sampled at 1 kHz."""
    f, _ = series(turbulent(rms=5.0, bw=200.0, seed=5), 50_000)
    assert np.std(f) == pytest.approx(5.0, rel=0.03)


def test_rms_holds_from_the_first_sample() -> None:
    """Stationary start: the spread over seeds at t = 0 is already the configured one."""
    first = []
    rate = []
    for s in range(2000):
        d = turbulent(rms=10.0, bw=3.0, seed=s)
        first.append(d.force_n(0.0))
        rate.append(d.rate_n_s)
    assert np.std(first) == pytest.approx(10.0, rel=0.06)
    assert np.std(rate) == pytest.approx(10.0 * 2.0 * math.pi * 3.0, rel=0.06)


def test_turbulence_rate_is_the_derivative_of_the_force() -> None:
    f, r = series(turbulent(rms=20.0, bw=2.0, seed=9), 20_000)
    central = (f[2:] - f[:-2]) / (2.0 * DT)
    rate = r[1:-1]
    # Least-squares slope of the differenced force on the rate: 1 if the rate is F'.
    assert np.dot(central, rate) / np.dot(rate, rate) == pytest.approx(1.0, abs=0.03)
    # The residual is the differencing error of a process whose F'' has a white
    # component: relative std ~ sqrt(4 zeta wn DT / 3) ~ 0.11 at 2 Hz.
    assert np.std(central - rate) < 0.15 * np.std(rate)


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        Disturbance(DisturbanceParams(), 0.0)
    with pytest.raises(ValueError):
        Disturbance(DisturbanceParams(turbulence_rms_n=1.0, turbulence_bandwidth_hz=0.0), DT)
