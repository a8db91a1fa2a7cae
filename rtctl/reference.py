"""Reference generator (the paper's "off-line simulator"): x_d and its derivatives.

Every generator gives x_d and its exact derivatives up to x_d''' (never by
differencing). `Reference.sample` runs once per control period: it fills a
`RefSample` in place and allocates nothing.
"""

from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np


@dataclass(slots=True)
class RefSample:
    """Reference position and its exact derivatives at one instant (SI)."""

    x_m: float = 0.0        # x1d
    v_m_s: float = 0.0      # x2d
    a_m_s2: float = 0.0     # x3d
    j_m_s3: float = 0.0     # x3d'


class Reference(ABC):
    """A reference trajectory. Subclasses fill `out` in place; `reset` rewinds any state."""

    @abstractmethod
    def sample(self, t_s: float, out: RefSample) -> None:
        """Fill `out` with x_d and its derivatives at `t_s` (once per period: no allocation)."""

    def reset(self) -> None:
        """Rewind internal state (stateless generators have none)."""


# --- minimum-snap polynomial ------------------------------------------------------------

# Peak |p'(s)| of the min-snap blend p(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 (at s = 1/2).
MIN_SNAP_PEAK_SPEED = 35.0 / 16.0


def _min_snap(s: float) -> tuple[float, float, float, float]:
    """p(s) and its first three derivatives wrt s, clamped outside [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    s2 = s * s
    s3 = s2 * s
    p = s3 * s * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s)))
    dp = s3 * (140.0 + s * (-420.0 + s * (420.0 - 140.0 * s)))
    ddp = s2 * (420.0 + s * (-1680.0 + s * (2100.0 - 840.0 * s)))
    dddp = s * (840.0 + s * (-5040.0 + s * (8400.0 - 4200.0 * s)))
    return p, dp, ddp, dddp


def min_snap_duration_s(distance_m: float, v_max_m_s: float) -> float:
    """Shortest min-snap duration whose peak speed (35/16 D/T) stays within `v_max_m_s`."""
    if v_max_m_s <= 0.0:
        raise ValueError("v_max_m_s must be > 0")
    return MIN_SNAP_PEAK_SPEED * abs(distance_m) / v_max_m_s


class MinSnapStep(Reference):
    """Move from x0 to x1 from t0 on along a 7th-order polynomial (zero v, a, j at both ends)."""

    def __init__(self, x0_m: float, x1_m: float, t0_s: float, duration_s: float) -> None:
        if duration_s <= 0.0:
            raise ValueError("duration_s must be > 0")
        self.x0_m, self.x1_m, self.t0_s, self.duration_s = x0_m, x1_m, t0_s, duration_s
        d = x1_m - x0_m
        self._k = (d, d / duration_s, d / duration_s ** 2, d / duration_s ** 3)

    @classmethod
    def for_peak_speed(cls, x0_m: float, x1_m: float, t0_s: float,
                       v_max_m_s: float) -> MinSnapStep:
        """The fastest min-snap step whose peak speed is `v_max_m_s`."""
        return cls(x0_m, x1_m, t0_s, min_snap_duration_s(x1_m - x0_m, v_max_m_s))

    @property
    def peak_speed_m_s(self) -> float:
        return MIN_SNAP_PEAK_SPEED * abs(self.x1_m - self.x0_m) / self.duration_s

    def sample(self, t_s: float, out: RefSample) -> None:
        p, dp, ddp, dddp = _min_snap((t_s - self.t0_s) / self.duration_s)
        k0, k1, k2, k3 = self._k
        out.x_m = self.x0_m + k0 * p
        out.v_m_s = k1 * dp
        out.a_m_s2 = k2 * ddp
        out.j_m_s3 = k3 * dddp


class RawStep(Reference):
    """x0 before t0, x1 from t0 on, all derivatives 0: the paper's unshaped step."""

    def __init__(self, x0_m: float, x1_m: float, t0_s: float) -> None:
        self.x0_m, self.x1_m, self.t0_s = x0_m, x1_m, t0_s

    def sample(self, t_s: float, out: RefSample) -> None:
        out.x_m = self.x1_m if t_s >= self.t0_s else self.x0_m
        out.v_m_s = out.a_m_s2 = out.j_m_s3 = 0.0


# --- exact 4th-order prefilter ----------------------------------------------------------

# Peak speed of the unit step response of omega^4/(s+omega)^4, per omega:
# v(t) = omega^4 t^3 e^(-omega t) / 6 peaks at omega t = 3, giving 4.5 e^-3 = 0.224.
PREFILTER_PEAK_SPEED = 4.5 * math.exp(-3.0)


def prefilter_omega_for_speed(distance_m: float, v_max_m_s: float) -> float:
    """Largest omega (rad/s) whose step of `distance_m` peaks at `v_max_m_s` (0.224 omega D)."""
    if v_max_m_s <= 0.0 or distance_m == 0.0:
        raise ValueError("need v_max_m_s > 0 and a non-zero distance")
    return v_max_m_s / (PREFILTER_PEAK_SPEED * abs(distance_m))


class _Prefilter4:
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
        for k in range(1, 4):
            term = term @ n * (dt_s / k)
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
        self._f = _Prefilter4(omega_rad_s, dt_s)
        self._k = 0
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
        self._k = 0

    def sample(self, t_s: float, out: RefSample) -> None:
        k = math.floor((t_s - self.t0_s) / self.dt_s + 0.5)
        if k < self._k:
            self.reset()
        f, x1, dt = self._f, self.x1_m, self.dt_s
        while self._k < k:
            f.step(x1, 0.0, dt)
            self._k += 1
        f.fill(out)


# --- sine with a smooth start ------------------------------------------------------------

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
            p, dp, ddp, dddp = _min_snap(tau / T)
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


# --- set-points joined by min-snap segments -----------------------------------------------

class Setpoints(Reference):
    """At times_s[i] the set-point becomes positions_m[i], reached by a min-snap move.

    Each move lasts `transition_s`. The reference starts at positions_m[0];
    consecutive times must be at least `transition_s` apart so moves never overlap.
    """

    def __init__(self, times_s: Sequence[float], positions_m: Sequence[float],
                 transition_s: float) -> None:
        times = [float(t) for t in times_s]
        pos = [float(p) for p in positions_m]
        if not times or len(times) != len(pos):
            raise ValueError("times_s and positions_m must be non-empty and of equal length")
        if transition_s <= 0.0:
            raise ValueError("transition_s must be > 0")
        for a, b in zip(times, times[1:]):
            if b - a < transition_s:
                raise ValueError(f"set-points at {a} s and {b} s are closer than transition_s")
        self.times_s, self.positions_m, self.transition_s = tuple(times), tuple(pos), transition_s
        # start point of each move: the previous set-point
        self._from = (pos[0],) + tuple(pos[:-1])
        self._i = 0

    @property
    def peak_speed_m_s(self) -> float:
        """Largest peak speed over the moves."""
        return max(MIN_SNAP_PEAK_SPEED * abs(b - a) / self.transition_s
                   for a, b in zip(self._from, self.positions_m))

    def reset(self) -> None:
        self._i = 0

    def sample(self, t_s: float, out: RefSample) -> None:
        times = self.times_s
        i = self._i
        # The active move is the last one started; sequential calls move i by 0 or 1.
        while i > 0 and t_s < times[i]:
            i -= 1
        n = len(times)
        while i + 1 < n and t_s >= times[i + 1]:
            i += 1
        self._i = i
        T = self.transition_s
        p, dp, ddp, dddp = _min_snap((t_s - times[i]) / T)
        x0 = self._from[i]
        d = self.positions_m[i] - x0
        out.x_m = x0 + d * p
        out.v_m_s = d * dp / T
        out.a_m_s2 = d * ddp / (T * T)
        out.j_m_s3 = d * dddp / (T * T * T)


# --- CSV profile through the prefilter --------------------------------------------------

_CSV_POSITION_UNITS = {"position_mm": 1e-3, "position_m": 1.0}


class _RowError(ValueError):
    """A bad row; the caller adds the file and line."""


def _read_profile_csv(path: Path) -> tuple[list[float], list[float]]:
    """Rows (time_s, position in the header's unit) -> (times s, positions m)."""
    times: list[float] = []
    pos: list[float] = []
    scale = None
    lineno = 0
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            for row in reader:
                lineno = reader.line_num
                cells = [c.strip() for c in row]
                if not any(cells) or cells[0].startswith("#"):
                    continue
                if scale is None:
                    if (len(cells) != 2 or cells[0] != "time_s"
                            or cells[1] not in _CSV_POSITION_UNITS):
                        raise _RowError(f"header must be 'time_s,position_mm' (or position_m), "
                                        f"got {','.join(cells)!r}")
                    scale = _CSV_POSITION_UNITS[cells[1]]
                    continue
                if len(cells) != 2:
                    raise _RowError(f"expected 2 columns, got {len(cells)}")
                try:
                    t, x = float(cells[0]), float(cells[1]) * scale
                except ValueError:
                    raise _RowError(f"not a number: {','.join(cells)!r}") from None
                if not (math.isfinite(t) and math.isfinite(x)):
                    raise _RowError("non-finite value")
                if times and t <= times[-1]:
                    raise _RowError(f"time {t} s is not after the previous {times[-1]} s")
                times.append(t)
                pos.append(x)
    except _RowError as exc:
        raise ValueError(f"{path}:{lineno}: {exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:  # raised while reading the next line
        raise ValueError(f"{path}:{lineno + 1}: unreadable line ({type(exc).__name__})") from None
    if scale is None:
        raise ValueError(f"{path}:1: empty file, expected a 'time_s,position_mm' header")
    if len(times) < 2:
        raise ValueError(f"{path}:{lineno}: need at least 2 data rows, got {len(times)}")
    return times, pos


class CsvProfile(Reference):
    """A CSV of (time_s, position_mm) knots, linearly interpolated, through the exact prefilter.

    The prefilter omega^4/(s+omega)^4 starts at rest at the first knot at
    t0_s + first time and is advanced sequentially on the dt_s grid, its input
    linear within each period, so the derivatives are exact derivatives of the
    position tracked. Before the first knot the input is the first position,
    after the last the last one. The filtered reference lags the knots by about
    4/omega on ramps.
    """

    def __init__(self, path: str | Path, omega_rad_s: float, dt_s: float,
                 t0_s: float = 0.0) -> None:
        self.path = Path(path)
        times, pos = _read_profile_csv(self.path)
        self.times_s = tuple(t0_s + t for t in times)
        self.positions_m = tuple(pos)
        self.omega_rad_s, self.dt_s = omega_rad_s, dt_s
        self._f = _Prefilter4(omega_rad_s, dt_s)
        self._k = 0
        self._j = 0
        self.reset()

    @property
    def end_time_s(self) -> float:
        """Time of the last knot (the filter still settles for some 10/omega after it)."""
        return self.times_s[-1]

    def reset(self) -> None:
        self._f.rest_at(self.positions_m[0])
        self._k = 0
        self._j = 0

    def _input(self, t_s: float) -> float:
        """Linear interpolation of the knots; sequential calls walk the segment index forward."""
        times, pos = self.times_s, self.positions_m
        if t_s <= times[0]:
            return pos[0]
        if t_s >= times[-1]:
            return pos[-1]
        j = self._j
        while t_s >= times[j + 1]:
            j += 1
        self._j = j
        return pos[j] + (pos[j + 1] - pos[j]) * (t_s - times[j]) / (times[j + 1] - times[j])

    def sample(self, t_s: float, out: RefSample) -> None:
        t_first, dt = self.times_s[0], self.dt_s
        k = math.floor((t_s - t_first) / dt + 0.5)
        if k < self._k:
            self.reset()
        f = self._f
        if self._k < k:
            r0 = self._input(t_first + self._k * dt)
            while self._k < k:
                self._k += 1
                r1 = self._input(t_first + self._k * dt)
                f.step(r0, (r1 - r0) / dt, dt)
                r0 = r1
        f.fill(out)
