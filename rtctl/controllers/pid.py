"""PID baseline (docs/model.md 3.1) on normalised signals, so the paper's gains apply as printed.

Error and measurement are fractions of full stroke, the output a fraction of
rated current: with P = 2, I = 0.5 /s, D = 0.1 s a full-stroke error asks for
twice the rated current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from rtctl.core.params import HydraulicParams
from rtctl.controllers.base import Controller
from rtctl.reference import RefSample
from rtctl.core.schema import Reader
from rtctl.core.units import MS


@dataclass(frozen=True, slots=True)
class PIDGains:
    """PID gains on normalised signals (error / stroke -> fraction of rated current)."""

    kp: float
    ki_per_s: float
    kd_s: float
    derivative_filter_s: float


def parse_pid_gains(r: Reader) -> PIDGains:
    """Validate the `controllers.pid` section: kp, ki (1/s), kd (s), derivative_filter_ms."""
    g = PIDGains(kp=r.number("kp", ge=0.0), ki_per_s=r.number("ki", ge=0.0),
                 kd_s=r.number("kd", ge=0.0),
                 derivative_filter_s=r.number("derivative_filter_ms", ge=0.0) * MS)
    r.done()
    return g


class PID(Controller):
    """Parallel PID: derivative on measurement through a first-order filter, anti-windup, bumpless.

    The integral term used at cycle k holds the errors of cycles before k
    (forward Euler), so `reset` makes the next output exactly the current applied.
    Anti-windup: the integrator moves towards saturation only until the output
    reaches the current limit, never beyond, and its own magnitude stays within
    the limit (as simple-pid clamps it).
    The model's valve null bias is compensated: the command is the PID's current minus
    the bias (the valve's spool is centred at -bias), so an identified bias costs no
    integral action.
    """

    name: ClassVar[str] = "pid"
    # each term as a fraction of rated current
    term_names: ClassVar[tuple[str, ...]] = ("pid_p", "pid_i", "pid_d")

    def __init__(self, kp: float, ki_per_s: float, kd_s: float, derivative_filter_s: float,
                 stroke_m: float, rated_current_a: float, current_limit_a: float,
                 null_bias_a: float = 0.0) -> None:
        if min(kp, ki_per_s, kd_s, derivative_filter_s) < 0.0:
            raise ValueError("PID gains and the derivative filter time must be >= 0")
        if stroke_m <= 0.0 or rated_current_a <= 0.0 or current_limit_a <= 0.0:
            raise ValueError("stroke_m, rated_current_a and current_limit_a must be > 0")
        self.kp, self.ki_per_s, self.kd_s = kp, ki_per_s, kd_s
        self.derivative_filter_s = derivative_filter_s
        self.stroke_m, self.rated_current_a = stroke_m, rated_current_a
        self.current_limit_a = current_limit_a
        if not (math.isfinite(null_bias_a) and abs(null_bias_a) < current_limit_a):
            raise ValueError("null_bias_a must be finite and inside the current limit")
        self.null_bias_a = null_bias_a
        self._bias = null_bias_a / rated_current_a   # fraction of rated
        self._inv_stroke = 1.0 / stroke_m
        self._lim = current_limit_a / rated_current_a   # output limit, fraction of rated
        self._i = 0.0            # integral term for the next output
        self._d = 0.0            # filtered derivative term
        self._y_prev = math.nan  # last normalised measurement; NaN until reset/first update
        self._p_out = self._i_out = self._d_out = 0.0
        self._alpha_dt = math.nan          # dt for which the filter pole `_alpha` was computed
        self._alpha = 0.0

    @classmethod
    def from_gains(cls, gains: PIDGains, model: HydraulicParams, current_limit_a: float) -> PID:
        """Build from configured gains; stroke and rated current come from the nominal model."""
        return cls(gains.kp, gains.ki_per_s, gains.kd_s, gains.derivative_filter_s,
                   model.stroke_m, model.rated_current_a, current_limit_a,
                   model.valve_null_bias_a)

    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        """Seed the state so that the next output, for unchanged inputs, is `u_a`."""
        e = (ref.x_m - y_m) * self._inv_stroke
        lim = self._lim
        self._y_prev = y_m * self._inv_stroke
        self._d = 0.0
        self._i = min(max(u_a / self.rated_current_a + self._bias - self.kp * e, -lim), lim)
        self._p_out, self._i_out, self._d_out = self.kp * e, self._i, 0.0

    def restart(self, ref: RefSample, y_m: float, null_current_a: float) -> None:
        """Integrator and derivative empty: the first output is the proportional action alone
        (seeding the integrator to a null current would hold back a large error's P term,
        -kp e in the integrator taking 1/ki = 2 s to unwind)."""
        self.reset(ref, y_m, 0.0)
        self._i = 0.0
        self._i_out = 0.0

    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        """One cycle; `u_last_a` is not needed (the anti-windup uses the PID's own limit)."""
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        inv = self._inv_stroke
        y = y_m * inv
        e = (ref.x_m - y_m) * inv
        if self._y_prev != self._y_prev:  # NaN: first call without reset
            self._y_prev = y
        p = self.kp * e
        # Derivative of -y through 1/(Tf s + 1), exact for y linear within the period.
        if dt_s != self._alpha_dt:
            tf = self.derivative_filter_s
            self._alpha = math.exp(-dt_s / tf) if tf > 0.0 else 0.0
            self._alpha_dt = dt_s
        alpha = self._alpha
        d = alpha * self._d - self.kd_s * (1.0 - alpha) * (y - self._y_prev) / dt_s
        i = self._i
        u = p + i + d
        lim = self._lim

        # Integrate for the next cycle without driving the output further into saturation.
        i_next = i + self.ki_per_s * e * dt_s
        if i_next > i:
            i_next = min(i_next, max(i, lim - p - d))
        elif i_next < i:
            i_next = max(i_next, min(i, -lim - p - d))
        self._i = min(max(i_next, -lim), lim)

        self._d = d
        self._y_prev = y
        self._p_out, self._i_out, self._d_out = p, i, d
        return min(max(u - self._bias, -lim), lim) * self.rated_current_a

    def terms(self) -> tuple[float, ...]:
        return (self._p_out, self._i_out, self._d_out)
