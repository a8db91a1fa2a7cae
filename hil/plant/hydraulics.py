"""Servo valve + symmetric cylinder + nozzle with hard end stops (docs/model.md section 1).

States: spool position xv (m), load pressure P_L (Pa), piston position x (m),
velocity v (m/s). Inputs, held over each step (zero-order hold): valve current
i (A) and disturbance force F_d (N, > 0 opposes positive travel).

Integration (docs/model.md section 4): the spool lag is linear with a constant input
over the step, so it is advanced by its exact solution; P_L, x and v are
advanced by fixed RK4 sub-steps, sized from the fastest eigenvalue of the
hydraulic-mechanical part (omega_h ~ 2.8e3 rad/s for the test bed). The sub-steps are
one kernel (`advance`, compiled by `rtctl.core.jit`) over a float64 state array and the
coefficients `coefficients` derives from the parameters (`set_substep`: the sub-step's); `Plant`
is its Python face. The identification's fit runs the same kernel on the same coefficients.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.core.jit import kernel
from rtctl.core.params import HydraulicParams, check_substeps

# The state array: xv, P_L, x, v, and the stop the piston rests on (-1, 0, +1).
XV, PL, X, V, STOP = range(5)
N_STATE = 5
# The coefficient array (`coefficients`); the last three follow the sub-step (`set_substep`).
(I_MAX, BIAS, KV, PS, CQ, CPAP, CPCTL, APM, BM, KM, INV_M, FRICTION, FC_M, DFS_M, INV_VST2,
 VS2, STROKE, H, E_HALF, E_FULL) = range(20)
N_COEF = 20


@kernel
def advance(s: np.ndarray, c: np.ndarray, current_a: float, force_n: float, n: int) -> int:
    """`n` RK4 sub-steps of c[H] with current_a (A) and force_n (N) held: updates the state
    array `s` in place and returns the end-stop arrivals among them."""
    # float(): Python floats when this runs uncompiled (numpy scalars are slower); a no-op compiled.
    i_max = float(c[I_MAX])
    i = current_a + float(c[BIAS])   # the spool is centred at -bias, and saturates on its stroke
    i = i if i < i_max else i_max
    if i < -i_max:
        i = -i_max
    xt = float(c[KV]) * i    # spool target; the lag tau_v is docs/model.md's, the paper omits it
    ps = float(c[PS])
    cq = float(c[CQ])
    cpap = float(c[CPAP])
    cpctl = float(c[CPCTL])
    apm = float(c[APM])
    bm = float(c[BM])
    km = float(c[KM])
    fm = force_n * float(c[INV_M])
    friction = c[FRICTION] != 0.0
    fc_m = float(c[FC_M])
    dfs_m = float(c[DFS_M])
    inv_vst2 = float(c[INV_VST2])
    vs2 = float(c[VS2])
    sqrt = math.sqrt
    stroke = float(c[STROKE])
    h = float(c[H])
    h2 = 0.5 * h
    h6 = h / 6.0
    e_half = float(c[E_HALF])
    e_full = float(c[E_FULL])
    xv = float(s[XV])
    P = float(s[PL])
    x = float(s[X])
    v = float(s[V])
    stop = int(s[STOP])
    hits = 0
    for _ in range(n):
        dxv = xv - xt
        xa = xv
        xm = xt + dxv * e_half
        xe = xt + dxv * e_full
        if stop != 0:
            # Held: m v' would be Ap P_L - k x - F_d (v = 0); leave when it points away.
            net = apm * P - km * x - fm
            if (net > 0.0) if stop < 0 else (net < 0.0):
                stop = 0
        if stop == 0:
            a = ps - P if xa >= 0.0 else ps + P
            k1p = (cq * xa * sqrt(a) if a > 0.0 else 0.0) - cpap * v - cpctl * P
            k1v = apm * P - bm * v - km * x - fm
            if friction:
                vv = v * v
                k1v -= (fc_m + dfs_m / (1.0 + vv * inv_vst2)) * v / sqrt(vv + vs2)
            P2 = P + h2 * k1p
            x2 = x + h2 * v
            v2 = v + h2 * k1v
            a = ps - P2 if xm >= 0.0 else ps + P2
            k2p = (cq * xm * sqrt(a) if a > 0.0 else 0.0) - cpap * v2 - cpctl * P2
            k2v = apm * P2 - bm * v2 - km * x2 - fm
            if friction:
                vv = v2 * v2
                k2v -= (fc_m + dfs_m / (1.0 + vv * inv_vst2)) * v2 / sqrt(vv + vs2)
            P3 = P + h2 * k2p
            x3 = x + h2 * v2
            v3 = v + h2 * k2v
            a = ps - P3 if xm >= 0.0 else ps + P3
            k3p = (cq * xm * sqrt(a) if a > 0.0 else 0.0) - cpap * v3 - cpctl * P3
            k3v = apm * P3 - bm * v3 - km * x3 - fm
            if friction:
                vv = v3 * v3
                k3v -= (fc_m + dfs_m / (1.0 + vv * inv_vst2)) * v3 / sqrt(vv + vs2)
            P4 = P + h * k3p
            x4 = x + h * v3
            v4 = v + h * k3v
            a = ps - P4 if xe >= 0.0 else ps + P4
            k4p = (cq * xe * sqrt(a) if a > 0.0 else 0.0) - cpap * v4 - cpctl * P4
            k4v = apm * P4 - bm * v4 - km * x4 - fm
            if friction:
                vv = v4 * v4
                k4v -= (fc_m + dfs_m / (1.0 + vv * inv_vst2)) * v4 / sqrt(vv + vs2)
            P += h6 * (k1p + 2.0 * (k2p + k3p) + k4p)
            x += h6 * (v + 2.0 * (v2 + v3) + v4)
            v += h6 * (k1v + 2.0 * (k2v + k3v) + k4v)
            # Arrival within the sub-step: inelastic impact, no penetration.
            if x <= 0.0:
                x = 0.0
                v = 0.0
                stop = -1
                hits += 1
            elif x >= stroke:
                x = stroke
                v = 0.0
                stop = 1
                hits += 1
        else:
            # Piston held (v = 0): only the chamber pressures evolve.
            a = ps - P if xa >= 0.0 else ps + P
            k1p = (cq * xa * sqrt(a) if a > 0.0 else 0.0) - cpctl * P
            P2 = P + h2 * k1p
            a = ps - P2 if xm >= 0.0 else ps + P2
            k2p = (cq * xm * sqrt(a) if a > 0.0 else 0.0) - cpctl * P2
            P3 = P + h2 * k2p
            a = ps - P3 if xm >= 0.0 else ps + P3
            k3p = (cq * xm * sqrt(a) if a > 0.0 else 0.0) - cpctl * P3
            P4 = P + h * k3p
            a = ps - P4 if xe >= 0.0 else ps + P4
            k4p = (cq * xe * sqrt(a) if a > 0.0 else 0.0) - cpctl * P4
            P += h6 * (k1p + 2.0 * (k2p + k3p) + k4p)
        # |P_L| <= Ps: with P1 + P2 = Ps (symmetric critically-centred valve),
        # P_L beyond +-Ps means a chamber below zero absolute pressure; the
        # oil cavitates instead, so the pressure stays at the bound. This
        # also bounds the explicit step near stall (P_L -> Ps at a stop),
        # where dQ_L/dP_L grows without limit.
        if P > ps:
            P = ps
        elif P < -ps:
            P = -ps
        xv = xe
    s[XV] = xv
    s[PL] = P
    s[X] = x
    s[V] = v
    s[STOP] = stop
    return hits


def coefficients(p: HydraulicParams) -> np.ndarray:
    """The kernel's constants for `p` (layout: the index names above); the sub-step's H, E_HALF,
    E_FULL are set by `set_substep`. `Plant` and the identification's fit both build them here."""
    c = np.zeros(N_COEF)
    cp = p.capacitance_gain_pa_per_m3
    c[I_MAX] = p.rated_current_a
    c[BIAS] = p.valve_null_bias_a
    c[KV] = p.spool_gain_m_per_a
    c[PS] = p.supply_pressure_pa
    # Q_L = kq * xv * sqrt(Ps -/+ P_L), so (4 beta/Vt) Q_L = cq * xv * sqrt(...)
    kq = p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3)
    c[CQ] = cp * kq
    c[CPAP] = cp * p.piston_area_m2
    c[CPCTL] = cp * p.leakage_m5_per_n_s
    c[APM] = p.piston_area_m2 / p.mass_kg
    c[BM] = p.damping_n_s_per_m / p.mass_kg
    c[KM] = p.spring_n_per_m / p.mass_kg
    c[INV_M] = 1.0 / p.mass_kg
    # Seal friction per unit mass: (fc + dfs / (1 + v^2 / vst^2)) * v / sqrt(v^2 + vs^2)
    c[FRICTION] = 1.0 if p.static_friction_n > 0.0 or p.coulomb_friction_n > 0.0 else 0.0
    c[FC_M] = p.coulomb_friction_n / p.mass_kg
    c[DFS_M] = (p.static_friction_n - p.coulomb_friction_n) / p.mass_kg
    c[INV_VST2] = 1.0 / p.stribeck_velocity_m_s ** 2
    c[VS2] = p.friction_smoothing_m_s ** 2
    c[STROKE] = p.stroke_m
    return c


def set_substep(c: np.ndarray, h_s: float, tau_s: float) -> None:
    """Put the sub-step h_s (s) and the spool lag's decay over it and its half (time constant
    tau_s) into the coefficient array `c`."""
    c[H] = h_s
    if tau_s > 0.0:
        c[E_HALF] = math.exp(-0.5 * h_s / tau_s)
        c[E_FULL] = math.exp(-h_s / tau_s)
    else:  # ideal valve: the spool follows the current at once
        c[E_HALF] = 0.0
        c[E_FULL] = 0.0


class Plant:
    """Electro-hydraulic servo simulator.

    End stops at x = 0 and x = stroke are perfectly inelastic: on arrival the
    position is clamped and the velocity zeroed; while held, only P_L evolves
    and the piston leaves the stop as soon as the net hydraulic + spring +
    disturbance force points away from it.
    """

    def __init__(self, params: HydraulicParams, x0_m: float = 0.0, *,
                 substep_s: float | None = None, period_s: float | None = None) -> None:
        """`period_s`: the step the plant will be advanced by; ValueError when that needs more
        than MAX_SUBSTEPS_PER_PERIOD sub-steps."""
        params.check()
        self._p = params
        if period_s is not None:
            check_substeps(params, period_s)
        if substep_s is None:
            substep_s = params.rk4_substep_s()
        if not substep_s > 0.0:
            raise ValueError("substep_s must be > 0")
        self._h_max = substep_s
        self._tau = params.spool_time_constant_s
        self._c = coefficients(params)
        self._s = np.zeros(N_STATE)
        self._stroke = params.stroke_m
        self._ps = params.supply_pressure_pa
        self._dt = -1.0
        self._n = 0
        self.reset(x0_m)
        # Compile (or load the cached machine code) now, not in a control loop's first period.
        advance(self._s, self._c, 0.0, 0.0, 0)

    def substeps(self, dt_s: float) -> float:
        """RK4 sub-steps a step of `dt_s` takes (a float: may be astronomically large)."""
        return max(1.0, math.ceil(dt_s / self._h_max - 1e-9))

    def _set_dt(self, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        n = max(1, math.ceil(dt_s / self._h_max - 1e-9))
        h = dt_s / n
        self._dt = dt_s
        self._n = n
        set_substep(self._c, h, self._tau)

    # ------------------------------------------------------------------ state

    def reset(self, x0_m: float) -> None:
        """Rest at x0_m (clamped to the stroke): spool centred, P_L = 0, hit count cleared."""
        x = min(max(float(x0_m), 0.0), self._stroke)
        s = self._s
        s[XV] = 0.0
        s[PL] = 0.0
        s[V] = 0.0
        s[X] = x
        s[STOP] = self._stop_side(x, 0.0)
        self.end_stop_hits = 0

    def _stop_side(self, x: float, v: float) -> int:
        """-1/+1 if a piston at x with velocity v rests on the lower/upper stop, else 0."""
        if x <= 0.0 and v <= 0.0:
            return -1
        if x >= self._stroke and v >= 0.0:
            return 1
        return 0

    def state(self) -> tuple[float, float, float, float]:
        """(xv m, P_L Pa, x m, v m/s)."""
        xv, pl, x, v, _ = self._s.tolist()
        return (xv, pl, x, v)

    def set_state(self, xv: float, P_L: float, x: float, v: float) -> None:
        """Overwrite the state; x is clamped to the stroke, P_L to [-Ps, Ps].

        A position on a stop with velocity into it (or zero) puts the piston
        on that stop with v = 0; this is not counted as a hit.
        """
        s = self._s
        s[XV] = float(xv)
        s[PL] = min(max(float(P_L), -self._ps), self._ps)
        x = min(max(float(x), 0.0), self._stroke)
        v = float(v)
        stop = self._stop_side(x, v)
        s[STOP] = stop
        s[X] = x
        s[V] = 0.0 if stop else v

    @property
    def params(self) -> HydraulicParams:
        return self._p

    @property
    def x_m(self) -> float:
        return self._s.item(X)

    @property
    def v_m_s(self) -> float:
        return self._s.item(V)

    def spool_current_a(self) -> float:
        """The current whose spool target is the spool's present position (a stuck spool's)."""
        return float(self._s[XV] / self._c[KV] - self._c[BIAS])

    @property
    def at_end_stop(self) -> bool:
        return self._s.item(STOP) != 0.0

    @property
    def substeps_per_step(self) -> int:
        """RK4 sub-steps per step() at the last dt_s (0 before the first step)."""
        return self._n

    # ------------------------------------------------------------------- step

    def step(self, current_a: float, force_n: float, dt_s: float) -> None:
        """Advance dt_s with current_a (A) and force_n (N) held constant."""
        if dt_s != self._dt:
            self._set_dt(dt_s)
        # float(): one compiled signature, whatever number type the caller holds.
        self.end_stop_hits += advance(self._s, self._c, float(current_a), float(force_n), self._n)
