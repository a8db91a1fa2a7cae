"""Sines with a smooth (min-snap) start: one tone, a linear chirp, and a Schroeder-phased multisine."""

from __future__ import annotations

import math
from typing import Sequence

from rtctl.reference.base import Reference, RefSample
from rtctl.reference.min_snap import min_snap_blend


class Sine(Reference):
    """center + A(t) sin(2 pi f (t - t0)) from t0 on, A(t) rising along a min-snap over ramp_s.

    The envelope has zero slope, curvature and jerk at both ends of the ramp, so
    x_d''' is continuous; derivatives follow by the product rule. ramp_s = 0
    starts at full amplitude (x_d' jumps at t0).
    """

    def __init__(self, center_m: float, amplitude_m: float, frequency_hz: float, t0_s: float,
                 ramp_s: float) -> None:
        if frequency_hz <= 0.0 or ramp_s < 0.0:
            raise ValueError("need frequency_hz > 0 and ramp_s >= 0")
        self.center_m, self.amplitude_m, self.frequency_hz = center_m, amplitude_m, frequency_hz
        self.t0_s, self.ramp_s = t0_s, ramp_s
        self._w = 2.0 * math.pi * frequency_hz

    def sample(self, t_s: float, out: RefSample) -> None:
        tau = t_s - self.t0_s
        if tau <= 0.0:
            out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3 = self.center_m, 0.0, 0.0, 0.0
            return
        amp, T = self.amplitude_m, self.ramp_s
        if T > 0.0:
            p, dp, ddp, dddp = min_snap_blend(tau / T)
            e0, e1, e2, e3 = amp * p, amp * dp / T, amp * ddp / (T * T), amp * dddp / (T * T * T)
        else:
            e0, e1, e2, e3 = amp, 0.0, 0.0, 0.0
        w = self._w
        sn, cs = math.sin(w * tau), math.cos(w * tau)
        # derivatives of sin(w tau): s0..s3
        s1, s2, s3 = w * cs, -w * w * sn, -w * w * w * cs
        out.x_m = self.center_m + e0 * sn
        out.v_m_s = e1 * sn + e0 * s1
        out.a_m_s2 = e2 * sn + 2.0 * e1 * s1 + e0 * s2
        out.j_m_s3 = e3 * sn + 3.0 * e2 * s1 + 3.0 * e1 * s2 + e0 * s3


def _ramp(amp: float, tau: float, T: float) -> tuple[float, float, float, float]:
    """The min-snap amplitude envelope over ramp T and its first three derivatives at tau."""
    if T <= 0.0:
        return amp, 0.0, 0.0, 0.0
    p, dp, ddp, dddp = min_snap_blend(tau / T)
    return amp * p, amp * dp / T, amp * ddp / (T * T), amp * dddp / (T * T * T)


class Chirp(Reference):
    """center + A(t) sin(phi(t - t0)): the frequency sweeps linearly from f0 to f1 over sweep_s,
    then stays at f1; A(t) rises along `Sine`'s min-snap ramp. Derivatives are exact; where the
    sweep ends the acceleration steps by A (w1 - w0) / sweep_s cos(phi) (small for a slow sweep:
    12 mm/s^2 for the `chirp` scenario's)."""

    def __init__(self, center_m: float, amplitude_m: float, f0_hz: float, f1_hz: float, sweep_s: float,
                 t0_s: float, ramp_s: float) -> None:
        if f0_hz <= 0.0 or f1_hz <= 0.0 or sweep_s <= 0.0 or ramp_s < 0.0:
            raise ValueError("need f0_hz, f1_hz, sweep_s > 0 and ramp_s >= 0")
        self.center_m, self.amplitude_m, self.t0_s, self.ramp_s = center_m, amplitude_m, t0_s, ramp_s
        self.f0_hz, self.f1_hz, self.sweep_s = f0_hz, f1_hz, sweep_s
        self._w0, self._w1 = 2.0 * math.pi * f0_hz, 2.0 * math.pi * f1_hz
        self._dw = (self._w1 - self._w0) / sweep_s     # phi'' during the sweep

    def sample(self, t_s: float, out: RefSample) -> None:
        tau = t_s - self.t0_s
        if tau <= 0.0:
            out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3 = self.center_m, 0.0, 0.0, 0.0
            return
        e0, e1, e2, e3 = _ramp(self.amplitude_m, tau, self.ramp_s)
        T = self.sweep_s
        if tau <= T:
            phi, w, dw = self._w0 * tau + 0.5 * self._dw * tau * tau, self._w0 + self._dw * tau, self._dw
        else:
            phi, w, dw = self._w0 * T + 0.5 * self._dw * T * T + self._w1 * (tau - T), self._w1, 0.0
        sn, cs = math.sin(phi), math.cos(phi)
        s1 = w * cs
        s2 = -w * w * sn + dw * cs
        s3 = -3.0 * w * dw * sn - w * w * w * cs
        out.x_m = self.center_m + e0 * sn
        out.v_m_s = e1 * sn + e0 * s1
        out.a_m_s2 = e2 * sn + 2.0 * e1 * s1 + e0 * s2
        out.j_m_s3 = e3 * sn + 3.0 * e2 * s1 + 3.0 * e1 * s2 + e0 * s3


class MultiSine(Reference):
    """center + A(t) sum_k a_k sin(2 pi f_k (t - t0) + phi_k), A(t) the min-snap ramp of `Sine`.

    An excitation signal: the phases are Schroeder's, phi_k = -pi k (k - 1) / n, which keep
    the peak of the sum near sqrt(2 n) times one component's RMS instead of n times its
    amplitude, so the excitation stays within the stroke and the current limit.
    """

    def __init__(self, center_m: float, amplitudes_m: Sequence[float], frequencies_hz: Sequence[float],
                 t0_s: float, ramp_s: float) -> None:
        amps = tuple(float(a) for a in amplitudes_m)
        freqs = tuple(float(f) for f in frequencies_hz)
        if not amps or len(amps) != len(freqs):
            raise ValueError("amplitudes_m and frequencies_hz must be non-empty and of equal length")
        if any(f <= 0.0 for f in freqs) or any(a < 0.0 for a in amps) or ramp_s < 0.0:
            raise ValueError("need frequencies_hz > 0, amplitudes_m >= 0 and ramp_s >= 0")
        n = len(freqs)
        self.center_m, self.t0_s, self.ramp_s = center_m, t0_s, ramp_s
        self.amplitudes_m, self.frequencies_hz = amps, freqs
        self.phases_rad = tuple(-math.pi * k * (k - 1) / n for k in range(1, n + 1))
        self._terms = tuple(zip(amps, (2.0 * math.pi * f for f in freqs), self.phases_rad))

    def sample(self, t_s: float, out: RefSample) -> None:
        tau = t_s - self.t0_s
        if tau <= 0.0:
            out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3 = self.center_m, 0.0, 0.0, 0.0
            return
        # The sum S and its derivatives, then the envelope by the product rule (as Sine).
        s0 = s1 = s2 = s3 = 0.0
        sin, cos = math.sin, math.cos
        for a, w, phi in self._terms:
            sn, cs = sin(w * tau + phi), cos(w * tau + phi)
            aw = a * w
            s0 += a * sn
            s1 += aw * cs
            s2 -= aw * w * sn
            s3 -= aw * w * w * cs
        T = self.ramp_s
        if T > 0.0:
            e0, e1, e2, e3 = min_snap_blend(tau / T)
            e1, e2, e3 = e1 / T, e2 / (T * T), e3 / (T * T * T)
        else:
            e0, e1, e2, e3 = 1.0, 0.0, 0.0, 0.0
        out.x_m = self.center_m + e0 * s0
        out.v_m_s = e1 * s0 + e0 * s1
        out.a_m_s2 = e2 * s0 + 2.0 * e1 * s1 + e0 * s2
        out.j_m_s3 = e3 * s0 + 3.0 * e2 * s1 + 3.0 * e1 * s2 + e0 * s3
