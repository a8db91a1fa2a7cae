"""The exact critically damped 4th-order prefilter and a step through it."""

from __future__ import annotations

import math

import numpy as np

from rtctl.reference.base import Reference, RefSample


# Peak speed of the unit step response of omega^4/(s+omega)^4, per omega:
# v(t) = omega^4 t^3 e^(-omega t) / 6 peaks at omega t = 3, giving 4.5 e^-3 = 0.224.
PREFILTER_PEAK_SPEED = 4.5 * math.exp(-3.0)


def prefilter_omega_for_speed(distance_m: float, v_max_m_s: float) -> float:
    """Largest omega (rad/s) whose step of `distance_m` peaks at `v_max_m_s` (0.224 omega D)."""
    if v_max_m_s <= 0.0 or distance_m == 0.0:
        raise ValueError("need v_max_m_s > 0 and a non-zero distance")
    return v_max_m_s / (PREFILTER_PEAK_SPEED * abs(distance_m))


class FourthOrderPrefilter:
    """omega^4/(s+omega)^4 as the chain x'''' = w^4 (r-x) - 4w^3 x' - 6w^2 x'' - 4w x'''.

    Discretised exactly for an input that is linear within each period (a held
    step is slope 0): with the particular solution z_p = (r - 4 rho/w, rho, 0, 0)
    of a ramp r + rho t, z(k+1) = z_p(h) + Phi (z(k) - z_p(0)), Phi = exp(A h).
    The states are the output and its exact first three derivatives.
    """

    __slots__ = ("phi", "lag_s", "x", "v", "a", "j")

    def __init__(self, omega_rad_s: float, dt_s: float) -> None:
        if omega_rad_s <= 0.0 or dt_s <= 0.0:
            raise ValueError("need omega_rad_s > 0 and dt_s > 0")
        w = omega_rad_s
        a = np.array([[0.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 1.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0],
                      [-w ** 4, -4.0 * w ** 3, -6.0 * w ** 2, -4.0 * w]])
        # A has the single eigenvalue -w, so N = A + wI is nilpotent (N^4 = 0) and
        # exp(A h) = e^(-wh) (I + N h + N^2 h^2/2 + N^3 h^3/6) exactly.
        n = a + w * np.eye(4)
        phi = np.eye(4)
        term = np.eye(4)
        for order in range(1, 4):
            term = term @ n * (dt_s / order)
            phi = phi + term
        phi *= math.exp(-w * dt_s)
        self.phi = tuple(float(c) for c in phi.ravel())
        self.lag_s = 4.0 / w
        self.x = self.v = self.a = self.j = 0.0

    def rest_at(self, x_m: float) -> None:
        self.x, self.v, self.a, self.j = x_m, 0.0, 0.0, 0.0

    def step(self, r_m: float, rho_m_s: float, dt_s: float) -> None:
        """Advance one period with input r_m + rho_m_s * tau, tau in [0, dt_s]."""
        p = self.phi
        xp = r_m - self.lag_s * rho_m_s
        e0 = self.x - xp
        e1 = self.v - rho_m_s
        e2 = self.a
        e3 = self.j
        self.x = xp + rho_m_s * dt_s + p[0] * e0 + p[1] * e1 + p[2] * e2 + p[3] * e3
        self.v = rho_m_s + p[4] * e0 + p[5] * e1 + p[6] * e2 + p[7] * e3
        self.a = p[8] * e0 + p[9] * e1 + p[10] * e2 + p[11] * e3
        self.j = p[12] * e0 + p[13] * e1 + p[14] * e2 + p[15] * e3

    def fill(self, out: RefSample) -> None:
        out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3 = self.x, self.v, self.a, self.j


class PrefilterStep(Reference):
    """Step from x0 to x1 at t0 through the exact critically damped 4th-order prefilter.

    Sampled sequentially on the grid t0 + k dt: `sample(t)` advances to the
    nearest grid instant (skipping ahead if periods were missed) and rewinds via
    `reset` if time goes backwards. Values at grid instants are the continuous
    filter's exactly.
    """

    def __init__(self, x0_m: float, x1_m: float, t0_s: float, omega_rad_s: float,
                 dt_s: float) -> None:
        self.x0_m, self.x1_m, self.t0_s, self.dt_s = x0_m, x1_m, t0_s, dt_s
        self.omega_rad_s = omega_rad_s
        self._f = FourthOrderPrefilter(omega_rad_s, dt_s)
        self._periods_done = 0
        self.reset()

    @classmethod
    def for_peak_speed(cls, x0_m: float, x1_m: float, t0_s: float, v_max_m_s: float,
                       dt_s: float) -> PrefilterStep:
        """The fastest prefiltered step whose peak speed is `v_max_m_s`."""
        return cls(x0_m, x1_m, t0_s, prefilter_omega_for_speed(x1_m - x0_m, v_max_m_s), dt_s)

    @property
    def peak_speed_m_s(self) -> float:
        return PREFILTER_PEAK_SPEED * self.omega_rad_s * abs(self.x1_m - self.x0_m)

    def reset(self) -> None:
        self._f.rest_at(self.x0_m)
        self._periods_done = 0

    def sample(self, t_s: float, out: RefSample) -> None:
        period = math.floor((t_s - self.t0_s) / self.dt_s + 0.5)
        if period < self._periods_done:
            self.reset()
        f, x1, dt = self._f, self.x1_m, self.dt_s
        while self._periods_done < period:
            f.step(x1, 0.0, dt)
            self._periods_done += 1
        f.fill(out)
