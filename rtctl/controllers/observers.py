"""Third-order sliding-mode state observer (paper Eq. 17-19, docs/model.md 3.3 and 4).

The observer runs in observer-canonical coordinates (docs/model.md 4)

    xi1 = x1,  xi2 = x2 + a3 x1,  xi3 = x3 + a3 x2 + a2 x1
    xi1' = xi2 - a3 y + z1,  xi2' = xi3 - a2 y + z2,  xi3' = -a1 y + k_u u + d^ + z3

so every stiff term is an injection of the measured y and the estimation error obeys the
plain differentiator chain, perturbed only by d - d^ and by model error. Discretisation:
per sub-step the corrections z are held and the chain is integrated exactly with y
linear between samples, so the nominal model adds no truncation error at any step.

Variants of the corrections (e = y - xi1^):
  paper:  z1 = mu1 |e|^(1/2) sgn e,  z2 = mu2 |e|^(1/2) sgn e,  z3 = mu3 sgn e   (Eq. 18 as printed)
  levant: z1 = mu1 |e|^(2/3) sgn e,  z2 = mu2 |e|^(1/3) sgn e,  z3 = mu3 sgn e   (homogeneous)

Input-gain error (levant only, `input_gain_error` = rho > 0). The model's k_u u is wrong by
(k_u,true - k_u) u when the valve's flow gain differs from the model's: a perturbation of the
xi3 channel that grows with the current, up to rho k_u i_max (~5e5 m/s^3 for rho = 0.4 at
20 mA), far above a gain tuned for the disturbance alone. Once it exceeds mu3 the observer
leaves its sliding mode, x1^ drifts from y, the law saturates the current on the wrong state
and so raises the perturbation further: a runaway. The gains are therefore scheduled on the
current (a variable-gain differentiator): L(t) = L + rho k_u g(t) / 1.1, mu_i = k_i L(t)^(i/3),
where g is |u| held at its peak and released with the time constant `gain_hold_s` (the
residual of a DOB, or of the spool lag, outlives a drop of the current). At rest the gains are
those of L: the steady-state accuracy of the nominal tuning is kept.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rtctl.controllers.dob import DOB_COEFF_SIZE, DOB_STATE_SIZE, ChenDOB, dob_reset, dob_step
from rtctl.core.jit import ArrayField, kernel
from rtctl.controllers.model import ThirdOrderModel
from rtctl.controllers.observer_gains import LEVANT_COEFFS, ObserverGains

__all__ = ["SlidingModeObserver", "obs_reset", "obs_step", "obs_set_d_hat"]

Array = npt.NDArray[np.float64]

# The observer's state array (`SlidingModeObserver.state`): the canonical states, the estimates
# recovered from them (x1 m, x2 m/s, x3 m/s^2), d^ and z3 (m/s^3), the last sample y (m), the
# spool-lag state (A), the current's held peak (A) and the scheduled L and gains.
(OBS_XI1, OBS_XI2, OBS_XI3, OBS_X1, OBS_X2, OBS_X3, OBS_D_HAT, OBS_Z3, OBS_Y_PREV, OBS_U_F,
 OBS_U_PEAK, OBS_LIP, OBS_MU1, OBS_MU2, OBS_MU3) = range(15)
OBS_STATE_SIZE = 15
# Its coefficient array (`SlidingModeObserver.coeffs`): the model, the schedule (L at rest,
# rho k_u / 1.1, hold time), the modelled spool lag (0: none), the sub-steps and two flags (1.0
# or 0.0): square-root injection (variant paper) and a coupled DOB.
(OBS_A1, OBS_A2, OBS_A3, OBS_K_U, OBS_LIP0, OBS_RHO_KU, OBS_HOLD_S, OBS_TAU_V, OBS_SUBSTEPS,
 OBS_SQRT_INJECTION, OBS_HAS_DOB) = range(11)
OBS_COEFF_SIZE = 11


@kernel
def obs_schedule(st: Array, co: Array) -> None:
    """The scheduled gains for the held peak current (input_gain_error > 0; else unchanged)."""
    rho_ku = co[OBS_RHO_KU]
    if rho_ku > 0.0:
        lip = co[OBS_LIP0] + rho_ku * st[OBS_U_PEAK]
        st[OBS_LIP] = lip
        k1 = LEVANT_COEFFS[0]
        k2 = LEVANT_COEFFS[1]
        k3 = LEVANT_COEFFS[2]
        c = math.cbrt(lip)
        st[OBS_MU1] = k1 * c
        st[OBS_MU2] = k2 * c * c
        st[OBS_MU3] = k3 * lip


@kernel
def obs_recover(st: Array, co: Array, y: float) -> None:
    """x1^, x2^, x3^ from the canonical states and the sample `y`."""
    a2 = co[OBS_A2]
    a3 = co[OBS_A3]
    x2 = st[OBS_XI2] - a3 * y
    st[OBS_X1] = st[OBS_XI1]
    st[OBS_X2] = x2
    st[OBS_X3] = st[OBS_XI3] - a3 * x2 - a2 * y


@kernel
def obs_set_d_hat(st: Array, co: Array, dst: Array, dco: Array, d_hat: float) -> None:
    """Re-seed the DOB output (when there is a DOB) without touching the states."""
    if co[OBS_HAS_DOB] != 0.0:
        dob_reset(dst, dco, d_hat, st[OBS_XI3])
        st[OBS_D_HAT] = d_hat


@kernel
def obs_reset(st: Array, co: Array, dst: Array, dco: Array, y_m: float, x2_m_s: float,
              x3_m_s2: float, d_hat_m_s3: float, u_a: float) -> None:
    """Seed at x1 = y (see `SlidingModeObserver.reset`)."""
    a2 = co[OBS_A2]
    a3 = co[OBS_A3]
    st[OBS_U_F] = u_a
    st[OBS_U_PEAK] = abs(u_a)
    obs_schedule(st, co)
    st[OBS_Y_PREV] = y_m
    st[OBS_XI1] = y_m
    st[OBS_XI2] = x2_m_s + a3 * y_m
    st[OBS_XI3] = x3_m_s2 + a3 * x2_m_s + a2 * y_m
    st[OBS_Z3] = 0.0
    st[OBS_D_HAT] = 0.0
    obs_set_d_hat(st, co, dst, dco, d_hat_m_s3)
    obs_recover(st, co, y_m)


@kernel
def obs_step(st: Array, co: Array, dst: Array, dco: Array, y_m: float, u_a: float,
             dt_s: float) -> None:
    """One period of the observer (and of its DOB, `dst`/`dco`, when coupled): `y_m` measured
    now, `u_a` applied over the period just ended."""
    if dt_s == 0.0:
        raise ZeroDivisionError("observer step of dt_s = 0")
    if co[OBS_RHO_KU] > 0.0:
        au = abs(u_a)
        held = st[OBS_U_PEAK] * math.exp(-dt_s / co[OBS_HOLD_S])
        st[OBS_U_PEAK] = au if au > held else held
        obs_schedule(st, co)
    a1 = co[OBS_A1]
    a2 = co[OBS_A2]
    a3 = co[OBS_A3]
    mu1 = st[OBS_MU1]
    mu2 = st[OBS_MU2]
    mu3 = st[OBS_MU3]
    square_root_injection = co[OBS_SQRT_INJECTION] != 0.0
    has_dob = co[OBS_HAS_DOB] != 0.0
    n = int(co[OBS_SUBSTEPS])
    h = dt_s / n
    h2 = 0.5 * h * h
    h3 = h2 * h / 3.0
    ya = st[OBS_Y_PREV]
    rho = (y_m - ya) / dt_s              # slope of y over the period, m/s
    dy = rho * h
    ku = co[OBS_K_U]
    kuu = ku * u_a
    tau = co[OBS_TAU_V]
    alpha = 0.0
    g_avg = 0.0
    uf = st[OBS_U_F]
    if tau > 0.0:
        alpha = math.exp(-h / tau)
        g_avg = tau / h * (1.0 - alpha)      # mean of the lag's step response over h
    d = st[OBS_D_HAT]
    xi1 = st[OBS_XI1]
    xi2 = st[OBS_XI2]
    xi3 = st[OBS_XI3]
    z3 = 0.0
    for _ in range(n):
        e = ya - xi1
        if e > 0.0:
            sg = 1.0
        elif e < 0.0:
            sg = -1.0
        else:
            sg = 0.0
        ae = e * sg
        if square_root_injection:
            r = math.sqrt(ae)
            z1 = mu1 * r * sg
            z2 = mu2 * r * sg
        else:
            r = math.cbrt(ae)
            z1 = mu1 * r * r * sg
            z2 = mu2 * r * sg
        z3 = mu3 * sg
        if tau > 0.0:
            kuu = ku * (u_a + (uf - u_a) * g_avg)
            uf = u_a + (uf - u_a) * alpha
        # Exact integration over h of the chain with z held and y = ya + rho t; a1 y is held
        # at ya (with a1 ~ 3e4 1/s^3 its drift over h is ~1e-4 m/s^2).
        c3 = kuu + d + z3 - a1 * ya
        c2 = xi3 - a2 * ya + z2
        n3 = xi3 + h * c3
        n2 = xi2 + h * c2 + h2 * (c3 - a2 * rho)
        n1 = xi1 + h * (xi2 - a3 * ya + z1) + h2 * (c2 - a3 * rho) + h3 * (c3 - a2 * rho)
        if has_dob:
            d = dob_step(dst, dco, xi3, a1 * ya, kuu, h, n3)
        xi1 = n1
        xi2 = n2
        xi3 = n3
        ya += dy
    st[OBS_XI1] = xi1
    st[OBS_XI2] = xi2
    st[OBS_XI3] = xi3
    st[OBS_D_HAT] = d
    st[OBS_Z3] = z3
    if tau > 0.0:
        st[OBS_U_F] = uf
    st[OBS_Y_PREV] = y_m
    obs_recover(st, co, y_m)


class SlidingModeObserver:
    """The state observer, optionally coupled with a Chen DOB on the xi3 channel.

    With a DOB, d^ enters the observer model (docs/model.md 4, first option): the sign term then
    estimates only the residual d - d^, and d^ integrates kd * z3.
    Estimates after `step`: x1, x2, x3 (m, m/s, m/s^2), d_hat (m/s^3), and xi1..xi3.
    `state` and `coeffs` are the kernels' arrays (layout: the OBS_* indices), updated in place;
    with a DOB the kernels also update the DOB's own arrays.
    """

    __slots__ = ("state", "coeffs", "dob", "dob_state", "dob_coeffs")

    a1 = ArrayField("coeffs", OBS_A1, "1/s^3")
    a2 = ArrayField("coeffs", OBS_A2, "1/s^2")
    a3 = ArrayField("coeffs", OBS_A3, "1/s")
    k_u = ArrayField("coeffs", OBS_K_U, "m/s^3 per A")
    lip0 = ArrayField("coeffs", OBS_LIP0, "L at rest, m/s^3")
    rho_ku = ArrayField("coeffs", OBS_RHO_KU, "rho k_u / 1.1 of the schedule, m/s^3 per A")
    hold_s = ArrayField("coeffs", OBS_HOLD_S, "release time constant of the held peak, s")
    tau_v = ArrayField("coeffs", OBS_TAU_V, "modelled spool lag, s (0: none)")
    substeps = ArrayField("coeffs", OBS_SUBSTEPS, "integration sub-steps per period", int)
    square_root_injection = ArrayField("coeffs", OBS_SQRT_INJECTION, "variant paper", bool)
    xi1 = ArrayField("state", OBS_XI1, "m")
    xi2 = ArrayField("state", OBS_XI2, "m/s")
    xi3 = ArrayField("state", OBS_XI3, "m/s^2")
    x1 = ArrayField("state", OBS_X1, "m")
    x2 = ArrayField("state", OBS_X2, "m/s")
    x3 = ArrayField("state", OBS_X3, "m/s^2")
    d_hat = ArrayField("state", OBS_D_HAT, "m/s^3")
    z3 = ArrayField("state", OBS_Z3, "the last sub-step's sign term, m/s^3")
    y_prev = ArrayField("state", OBS_Y_PREV, "the last sample, m")
    u_f = ArrayField("state", OBS_U_F, "the modelled spool's current, A")
    u_peak = ArrayField("state", OBS_U_PEAK, "the current's held peak, A")
    lip = ArrayField("state", OBS_LIP, "scheduled L, m/s^3")
    mu1 = ArrayField("state", OBS_MU1)
    mu2 = ArrayField("state", OBS_MU2)
    mu3 = ArrayField("state", OBS_MU3, "m/s^3")

    def __init__(self, model: ThirdOrderModel, gains: ObserverGains,
                 dob: ChenDOB | None = None, valve_lag_s: float = 0.0) -> None:
        if gains.model_valve_lag and not valve_lag_s > 0.0:
            raise ValueError("model_valve_lag needs the nominal spool time constant > 0")
        co = np.zeros(OBS_COEFF_SIZE)
        co[OBS_A1], co[OBS_A2], co[OBS_A3], co[OBS_K_U] = model.a1, model.a2, model.a3, model.k_u
        # Scheduled gains (input_gain_error > 0): L(t) = lip0 + rho k_u g(t) / 1.1.
        co[OBS_LIP0] = gains.lipschitz_m_s3
        co[OBS_RHO_KU] = gains.input_gain_error * model.k_u / LEVANT_COEFFS[2]
        co[OBS_HOLD_S] = gains.gain_hold_s
        # The third-order model omits the spool lag (docs/model.md 2); with model_valve_lag the
        # observer feeds its model the nominal spool response instead of the raw current.
        co[OBS_TAU_V] = valve_lag_s if gains.model_valve_lag else 0.0
        co[OBS_SUBSTEPS] = gains.substeps
        # The injection terms' powers of |e|: variant `paper` uses |e|^(1/2) in z1 and z2 (Eq. 18
        # as printed), `levant` |e|^(2/3) and |e|^(1/3) (the homogeneous differentiator).
        co[OBS_SQRT_INJECTION] = 1.0 if gains.variant == "paper" else 0.0
        co[OBS_HAS_DOB] = 0.0 if dob is None else 1.0
        st = np.zeros(OBS_STATE_SIZE)
        st[OBS_MU1], st[OBS_MU2], st[OBS_MU3] = gains.mu1, gains.mu2, gains.mu3
        st[OBS_LIP] = gains.lipschitz_m_s3
        self.state = st
        self.coeffs = co
        self.dob = dob
        # Without a DOB the kernels get unused arrays of the DOB's layout: one signature.
        self.dob_state = dob.state if dob is not None else np.zeros(DOB_STATE_SIZE)
        self.dob_coeffs = dob.coeffs if dob is not None else np.zeros(DOB_COEFF_SIZE)
        self.reset(0.0)

    def reset(self, y_m: float, x2_m_s: float = 0.0, x3_m_s2: float = 0.0,
              d_hat_m_s3: float = 0.0, u_a: float = 0.0) -> None:
        """Seed at x1 = y with the given velocity, acceleration, d^ (with a DOB) and the
        current now applied (the spool-lag state, with model_valve_lag)."""
        obs_reset(self.state, self.coeffs, self.dob_state, self.dob_coeffs, y_m, x2_m_s,
                  x3_m_s2, d_hat_m_s3, u_a)

    def set_d_hat(self, d_hat_m_s3: float) -> None:
        """Re-seed the DOB output (bumpless start) without touching the states."""
        obs_set_d_hat(self.state, self.coeffs, self.dob_state, self.dob_coeffs, d_hat_m_s3)

    def step(self, y_m: float, u_a: float, dt_s: float) -> None:
        """Advance from the previous sample to this one: `y_m` measured now, `u_a` applied
        over the period just ended."""
        obs_step(self.state, self.coeffs, self.dob_state, self.dob_coeffs, y_m, u_a, dt_s)
