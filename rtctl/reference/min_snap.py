"""The minimum-snap blend, a step along it, and set-points joined by min-snap moves."""

from __future__ import annotations

from typing import Sequence

from rtctl.reference.base import Reference, RefSample


# Peak |p'(s)| of the min-snap blend p(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 (at s = 1/2).
MIN_SNAP_PEAK_SPEED = 35.0 / 16.0


def min_snap_blend(s: float) -> tuple[float, float, float, float]:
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
        self._scales = (d, d / duration_s, d / duration_s ** 2, d / duration_s ** 3)

    @classmethod
    def for_peak_speed(cls, x0_m: float, x1_m: float, t0_s: float,
                       v_max_m_s: float) -> MinSnapStep:
        """The fastest min-snap step whose peak speed is `v_max_m_s`."""
        return cls(x0_m, x1_m, t0_s, min_snap_duration_s(x1_m - x0_m, v_max_m_s))

    @property
    def peak_speed_m_s(self) -> float:
        return MIN_SNAP_PEAK_SPEED * abs(self.x1_m - self.x0_m) / self.duration_s

    def sample(self, t_s: float, out: RefSample) -> None:
        p, dp, ddp, dddp = min_snap_blend((t_s - self.t0_s) / self.duration_s)
        scale_x, scale_v, scale_a, scale_j = self._scales
        out.x_m = self.x0_m + scale_x * p
        out.v_m_s = scale_v * dp
        out.a_m_s2 = scale_a * ddp
        out.j_m_s3 = scale_j * dddp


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
        self._move = 0

    @property
    def peak_speed_m_s(self) -> float:
        """Largest peak speed over the moves."""
        return max(MIN_SNAP_PEAK_SPEED * abs(b - a) / self.transition_s
                   for a, b in zip(self._from, self.positions_m))

    def reset(self) -> None:
        self._move = 0

    def sample(self, t_s: float, out: RefSample) -> None:
        times = self.times_s
        i = self._move
        # The active move is the last one started; sequential calls move i by 0 or 1.
        while i > 0 and t_s < times[i]:
            i -= 1
        n = len(times)
        while i + 1 < n and t_s >= times[i + 1]:
            i += 1
        self._move = i
        T = self.transition_s
        p, dp, ddp, dddp = min_snap_blend((t_s - times[i]) / T)
        x0 = self._from[i]
        d = self.positions_m[i] - x0
        out.x_m = x0 + d * p
        out.v_m_s = d * dp / T
        out.a_m_s2 = d * ddp / (T * T)
        out.j_m_s3 = d * dddp / (T * T * T)
