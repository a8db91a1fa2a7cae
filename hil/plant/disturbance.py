"""Water-flow force on the nozzle: constant + sine + band-limited turbulence + optional step or impulse.

The turbulence is seeded white noise through a second-order Butterworth
low-pass (natural frequency = the -3 dB bandwidth, zeta = 1/sqrt(2)),
discretised exactly: the state (y, y') is advanced by the filter's transition
matrix and a Gaussian increment whose covariance keeps the stationary
covariance exact at any sample period. It starts from a stationary draw, so the
RMS holds from t = 0. Second order (not first) because the filter state then
carries a finite derivative y', which the true lumped disturbance d(t) of
docs/model.md section 2 needs (it contains F_d').
"""

from __future__ import annotations

import math
import random

from rtctl.core.params import DisturbanceParams

_ZETA = 1.0 / math.sqrt(2.0)


class Disturbance:
    """F_d(t) in N, sampled once per period dt_s at increasing t_s."""

    def __init__(self, params: DisturbanceParams, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        if params.turbulence_rms_n < 0.0:
            raise ValueError("turbulence_rms_n must be >= 0")
        if params.turbulence_rms_n > 0.0 and not params.turbulence_bandwidth_hz > 0.0:
            raise ValueError("turbulence_bandwidth_hz must be > 0")
        self._p = params
        self._dt = dt_s
        self._c = params.constant_n
        self._amp = params.sine_amplitude_n
        self._w_sine = 2.0 * math.pi * params.sine_frequency_hz
        self._step = params.step_n
        self._t_step = params.step_time_s
        self._t_step_end = params.step_time_s + params.step_duration_s   # inf: a step
        self._rms = params.turbulence_rms_n
        self._random = self._rms > 0.0
        if self._random:
            self._init_filter(2.0 * math.pi * params.turbulence_bandwidth_hz, dt_s)
        self._rng = random.Random(params.seed)
        self.reset()

    def _init_filter(self, wn: float, h: float) -> None:
        """Transition matrix and Cholesky factor of the increment covariance for step h."""
        sig = _ZETA * wn
        wd = wn * math.sqrt(1.0 - _ZETA * _ZETA)
        e = math.exp(-sig * h)
        c = math.cos(wd * h)
        s = math.sin(wd * h)
        # exp(A h), A = [[0, 1], [-wn^2, -2 zeta wn]]
        f11 = e * (c + sig / wd * s)
        f12 = e * s / wd
        f21 = -e * wn * wn / wd * s
        f22 = e * (c - sig / wd * s)
        # Stationary covariance of (y, y') for unit var(y): diag(1, wn^2).
        # Increment covariance Qd = Pinf - Phi Pinf Phi^T (exact discretisation).
        w2 = wn * wn
        q11 = 1.0 - (f11 * f11 + f12 * f12 * w2)
        q12 = -(f11 * f21 + f12 * f22 * w2)
        q22 = w2 - (f21 * f21 + f22 * f22 * w2)
        l11 = math.sqrt(max(q11, 0.0))
        l21 = q12 / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
        self._f = (f11, f12, f21, f22)
        self._l = (l11, l21, l22)
        self._wn = wn

    def reset(self) -> None:
        """Restart the sequence from the seed."""
        self._rng.seed(self._p.seed)
        self._started = False
        self._t = 0.0
        self._y = 0.0      # turbulence, scaled to unit RMS
        self._yd = 0.0     # its time derivative, 1/s
        if self._random:
            g = self._rng.gauss
            self._y = g(0.0, 1.0)
            self._yd = self._wn * g(0.0, 1.0)

    def force_n(self, t_s: float) -> float:
        """F_d at t_s (N); each call after the first advances the turbulence by dt_s."""
        if self._random:
            if self._started:
                f11, f12, f21, f22 = self._f
                l11, l21, l22 = self._l
                g = self._rng.gauss
                z1 = g(0.0, 1.0)
                z2 = g(0.0, 1.0)
                y = self._y
                yd = self._yd
                self._y = f11 * y + f12 * yd + l11 * z1
                self._yd = f21 * y + f22 * yd + l21 * z1 + l22 * z2
            else:
                self._started = True
        self._t = t_s
        f = self._c + self._rms * self._y
        if self._amp != 0.0:
            f += self._amp * math.sin(self._w_sine * t_s)
        if self._step != 0.0 and self._t_step <= t_s < self._t_step_end:
            f += self._step
        return f

    @property
    def rate_n_s(self) -> float:
        """dF_d/dt (N/s) at the time of the last force_n() call.

        Analytic for the sine, the filter state y' for the turbulence; the
        step's impulse is left out (it is a Dirac at step_time_s).
        """
        r = self._rms * self._yd
        if self._amp != 0.0:
            r += self._amp * self._w_sine * math.cos(self._w_sine * self._t)
        return r

    @property
    def dt_s(self) -> float:
        return self._dt


class DelayedDisturbance:
    """A disturbance on its own time base, zero before `t0_s` (device time): a scenario's
    force switched on when its reference starts."""

    def __init__(self, inner: Disturbance, t0_s: float) -> None:
        self.inner = inner
        self.t0_s = t0_s

    def reset(self) -> None:
        self.inner.reset()

    def force_n(self, t_s: float) -> float:
        return self.inner.force_n(t_s - self.t0_s) if t_s >= self.t0_s else 0.0
