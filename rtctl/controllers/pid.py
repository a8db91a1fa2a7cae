"""PID baseline (docs/model.md 3.1) on normalised signals, so the paper's gains apply as printed.

Error and measurement are fractions of full stroke, the output a fraction of
rated current: with P = 2, I = 0.5 /s, D = 0.1 s a full-stroke error asks for
twice the rated current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rtctl.controllers.base import Controller
from rtctl.core.jit import ArrayField, kernel
from rtctl.core.params import HydraulicParams
from rtctl.reference import RefSample
from rtctl.core.schema import Reader
from rtctl.core.units import MS

Array = npt.NDArray[np.float64]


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


# The PID's state array (`PID.state`), fractions of rated current unless noted: the integral
# term for the next output, the filtered derivative term, the last normalised measurement (NaN
# until reset or the first update), the terms of the last output, and the filter pole with the
# period it was computed for (s).
PID_I, PID_D, PID_Y_PREV, PID_P_OUT, PID_I_OUT, PID_D_OUT, PID_ALPHA_DT, PID_ALPHA = range(8)
PID_STATE_SIZE = 8
# Its coefficient array (`PID.coeffs`): the gains (1, 1/s, s), the derivative filter's time
# constant (s), 1/stroke (1/m), the output limit and the valve's null bias (fractions of rated
# current), the rated current (A).
PID_KP, PID_KI, PID_KD, PID_TF, PID_INV_STROKE, PID_LIM, PID_BIAS, PID_RATED = range(8)
PID_COEFF_SIZE = 8


@kernel
def pid_reset(st: Array, co: Array, x_d: float, y_m: float, u_a: float) -> None:
    """Seed the state so that the next output, for unchanged inputs, is `u_a`."""
    inv = co[PID_INV_STROKE]
    kp = co[PID_KP]
    lim = co[PID_LIM]
    e = (x_d - y_m) * inv
    st[PID_Y_PREV] = y_m * inv
    st[PID_D] = 0.0
    i = u_a / co[PID_RATED] + co[PID_BIAS] - kp * e
    # min(max(i, -lim), lim) as Python evaluates it (NaN passes through)
    if -lim > i:
        i = -lim
    if lim < i:
        i = lim
    st[PID_I] = i
    st[PID_P_OUT] = kp * e
    st[PID_I_OUT] = i
    st[PID_D_OUT] = 0.0


@kernel
def pid_update(st: Array, co: Array, x_d: float, y_m: float, dt_s: float) -> float:
    """One cycle of the PID law: the command in A."""
    if not dt_s > 0.0:
        raise ValueError("dt_s must be > 0")
    inv = co[PID_INV_STROKE]
    kp = co[PID_KP]
    y = y_m * inv
    e = (x_d - y_m) * inv
    y_prev = st[PID_Y_PREV]
    if y_prev != y_prev:  # NaN: first call without reset
        y_prev = y
    p = kp * e
    # Derivative of -y through 1/(Tf s + 1), exact for y linear within the period.
    if dt_s != st[PID_ALPHA_DT]:
        tf = co[PID_TF]
        st[PID_ALPHA] = math.exp(-dt_s / tf) if tf > 0.0 else 0.0
        st[PID_ALPHA_DT] = dt_s
    alpha = st[PID_ALPHA]
    d = alpha * st[PID_D] - co[PID_KD] * (1.0 - alpha) * (y - y_prev) / dt_s
    i = st[PID_I]
    u = p + i + d
    lim = co[PID_LIM]

    # Integrate for the next cycle without driving the output further into saturation.
    # (min/max written out as Python evaluates them: the first argument unless the second is
    # strictly smaller/larger.)
    i_next = i + co[PID_KI] * e * dt_s
    if i_next > i:
        room = lim - p - d
        bound = room if room > i else i               # max(i, lim - p - d)
        if bound < i_next:
            i_next = bound                            # min(i_next, bound)
    elif i_next < i:
        room = -lim - p - d
        bound = room if room < i else i               # min(i, -lim - p - d)
        if bound > i_next:
            i_next = bound                            # max(i_next, bound)
    if -lim > i_next:
        i_next = -lim
    if lim < i_next:
        i_next = lim
    st[PID_I] = i_next

    st[PID_D] = d
    st[PID_Y_PREV] = y
    st[PID_P_OUT] = p
    st[PID_I_OUT] = i
    st[PID_D_OUT] = d
    out = u - co[PID_BIAS]
    if -lim > out:
        out = -lim
    if lim < out:
        out = lim
    return out * co[PID_RATED]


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
    `state` and `coeffs` are the kernels' arrays (layout: the PID_* indices).
    """

    name: ClassVar[str] = "pid"
    # each term as a fraction of rated current
    term_names: ClassVar[tuple[str, ...]] = ("pid_p", "pid_i", "pid_d")

    kp = ArrayField("coeffs", PID_KP)
    ki_per_s = ArrayField("coeffs", PID_KI, "1/s")
    kd_s = ArrayField("coeffs", PID_KD, "s")
    derivative_filter_s = ArrayField("coeffs", PID_TF, "s")
    rated_current_a = ArrayField("coeffs", PID_RATED, "A")

    def __init__(self, kp: float, ki_per_s: float, kd_s: float, derivative_filter_s: float,
                 stroke_m: float, rated_current_a: float, current_limit_a: float,
                 null_bias_a: float = 0.0) -> None:
        if min(kp, ki_per_s, kd_s, derivative_filter_s) < 0.0:
            raise ValueError("PID gains and the derivative filter time must be >= 0")
        if stroke_m <= 0.0 or rated_current_a <= 0.0 or current_limit_a <= 0.0:
            raise ValueError("stroke_m, rated_current_a and current_limit_a must be > 0")
        if not (math.isfinite(null_bias_a) and abs(null_bias_a) < current_limit_a):
            raise ValueError("null_bias_a must be finite and inside the current limit")
        self.stroke_m = stroke_m
        self.current_limit_a = current_limit_a
        self.null_bias_a = null_bias_a
        co = np.zeros(PID_COEFF_SIZE)
        co[PID_KP], co[PID_KI], co[PID_KD], co[PID_TF] = kp, ki_per_s, kd_s, derivative_filter_s
        co[PID_INV_STROKE] = 1.0 / stroke_m
        co[PID_LIM] = current_limit_a / rated_current_a
        co[PID_BIAS] = null_bias_a / rated_current_a
        co[PID_RATED] = rated_current_a
        st = np.zeros(PID_STATE_SIZE)
        st[PID_Y_PREV] = math.nan
        st[PID_ALPHA_DT] = math.nan
        self.coeffs = co
        self.state = st
        # Compile the kernels (or load them from the cache) now rather than in the first cycle,
        # on a copy of the state.
        scratch = st.copy()
        pid_reset(scratch, co, 0.0, 0.0, 0.0)
        pid_update(scratch, co, 0.0, 0.0, 1.0)

    @classmethod
    def from_gains(cls, gains: PIDGains, model: HydraulicParams, current_limit_a: float) -> PID:
        """Build from configured gains; stroke and rated current come from the nominal model."""
        return cls(gains.kp, gains.ki_per_s, gains.kd_s, gains.derivative_filter_s,
                   model.stroke_m, model.rated_current_a, current_limit_a,
                   model.valve_null_bias_a)

    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        """Seed the state so that the next output, for unchanged inputs, is `u_a`."""
        pid_reset(self.state, self.coeffs, ref.x_m, y_m, u_a)

    def restart(self, ref: RefSample, y_m: float, null_current_a: float) -> None:
        """Integrator and derivative empty: the first output is the proportional action alone
        (seeding the integrator to a null current would hold back a large error's P term,
        -kp e in the integrator taking 1/ki = 2 s to unwind)."""
        self.reset(ref, y_m, 0.0)
        self.state[PID_I] = 0.0
        self.state[PID_I_OUT] = 0.0

    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        """One cycle; `u_last_a` is not needed (the anti-windup uses the PID's own limit)."""
        return pid_update(self.state, self.coeffs, ref.x_m, y_m, dt_s)

    def terms(self) -> tuple[float, ...]:
        st = self.state
        return (st.item(PID_P_OUT), st.item(PID_I_OUT), st.item(PID_D_OUT))
