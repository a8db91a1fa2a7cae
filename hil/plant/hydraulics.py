"""Servo valve + symmetric cylinder + nozzle with hard end stops (docs/model.md section 1).

States: spool position xv (m), load pressure P_L (Pa), piston position x (m),
velocity v (m/s). Inputs, held over each step (zero-order hold): valve current
i (A) and disturbance force F_d (N, > 0 opposes positive travel).

Integration (docs/model.md section 4): the spool lag is linear with a constant input
over the step, so it is advanced by its exact solution; P_L, x and v are
advanced by fixed RK4 sub-steps, sized from the fastest eigenvalue of the
hydraulic-mechanical part (omega_h ~ 2.8e3 rad/s for the test bed). The loop is
written with plain floats because it runs once per control period.
"""

from __future__ import annotations

import math

from rtctl.core.params import HydraulicParams, check_substeps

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
        p = params
        cp = p.capacitance_gain_pa_per_m3
        self._ps = p.supply_pressure_pa
        self._i_max = p.rated_current_a
        self._kv = p.spool_gain_m_per_a
        self._tau = p.spool_time_constant_s
        self._stroke = p.stroke_m
        self._ap = p.piston_area_m2
        self._k = p.spring_n_per_m
        self._inv_m = 1.0 / p.mass_kg
        # Q_L = kq * xv * sqrt(Ps -/+ P_L), so (4 beta/Vt) Q_L = cq * xv * sqrt(...)
        kq = p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3)
        self._kq = kq
        self._cq = cp * kq
        self._cpap = cp * p.piston_area_m2
        self._cpctl = cp * p.leakage_m5_per_n_s
        self._apm = p.piston_area_m2 / p.mass_kg
        self._bm = p.damping_n_s_per_m / p.mass_kg
        self._km = p.spring_n_per_m / p.mass_kg
        self._bias = p.valve_null_bias_a
        # Seal friction per unit mass: (fc + dfs / (1 + v^2 / vst^2)) * v / sqrt(v^2 + vs^2)
        self._friction = p.static_friction_n > 0.0 or p.coulomb_friction_n > 0.0
        self._fc_m = p.coulomb_friction_n / p.mass_kg
        self._dfs_m = (p.static_friction_n - p.coulomb_friction_n) / p.mass_kg
        self._inv_vst2 = 1.0 / p.stribeck_velocity_m_s ** 2
        self._vs2 = p.friction_smoothing_m_s ** 2
        if period_s is not None:
            check_substeps(p, period_s)
        if substep_s is None:
            substep_s = p.rk4_substep_s()
        if not substep_s > 0.0:
            raise ValueError("substep_s must be > 0")
        self._h_max = substep_s
        self._dt = -1.0
        self._n = 0
        self._h = 0.0
        self._e_half = 0.0
        self._e_full = 0.0
        self.reset(x0_m)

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
        self._h = h
        if self._tau > 0.0:
            self._e_half = math.exp(-0.5 * h / self._tau)
            self._e_full = math.exp(-h / self._tau)
        else:  # ideal valve: the spool follows the current at once
            self._e_half = 0.0
            self._e_full = 0.0

    # ------------------------------------------------------------------ state

    def reset(self, x0_m: float) -> None:
        """Rest at x0_m (clamped to the stroke): spool centred, P_L = 0, hit count cleared."""
        self._xv = 0.0
        self._pl = 0.0
        self._v = 0.0
        self._x = min(max(float(x0_m), 0.0), self._stroke)
        self._stop = self._stop_side(self._x, 0.0)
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
        return (self._xv, self._pl, self._x, self._v)

    def set_state(self, xv: float, P_L: float, x: float, v: float) -> None:
        """Overwrite the state; x is clamped to the stroke, P_L to [-Ps, Ps].

        A position on a stop with velocity into it (or zero) puts the piston
        on that stop with v = 0; this is not counted as a hit.
        """
        self._xv = float(xv)
        self._pl = min(max(float(P_L), -self._ps), self._ps)
        x = min(max(float(x), 0.0), self._stroke)
        v = float(v)
        self._stop = self._stop_side(x, v)
        self._x = x
        self._v = 0.0 if self._stop else v

    @property
    def params(self) -> HydraulicParams:
        return self._p

    @property
    def x_m(self) -> float:
        return self._x

    @property
    def v_m_s(self) -> float:
        return self._v

    @property
    def pressure_pa(self) -> float:
        """Load pressure P_L = P1 - P2."""
        return self._pl

    @property
    def spool_m(self) -> float:
        return self._xv

    @property
    def at_end_stop(self) -> bool:
        return self._stop != 0

    @property
    def substeps_per_step(self) -> int:
        """RK4 sub-steps per step() at the last dt_s (0 before the first step)."""
        return self._n

    # ------------------------------------------------------------------- step

    def step(self, current_a: float, force_n: float, dt_s: float) -> None:
        """Advance dt_s with current_a (A) and force_n (N) held constant."""
        if dt_s != self._dt:
            self._set_dt(dt_s)
        i_max = self._i_max
        i = current_a + self._bias   # the spool is centred at -bias, and saturates on its stroke
        i = i if i < i_max else i_max
        if i < -i_max:
            i = -i_max
        xt = self._kv * i    # spool target; the lag tau_v is docs/model.md's, the paper omits it
        ps = self._ps
        cq = self._cq
        cpap = self._cpap
        cpctl = self._cpctl
        apm = self._apm
        bm = self._bm
        km = self._km
        fm = force_n * self._inv_m
        friction = self._friction
        fc_m = self._fc_m
        dfs_m = self._dfs_m
        inv_vst2 = self._inv_vst2
        vs2 = self._vs2
        sqrt = math.sqrt
        stroke = self._stroke
        h = self._h
        h2 = 0.5 * h
        h6 = h / 6.0
        e_half = self._e_half
        e_full = self._e_full
        xv = self._xv
        P = self._pl
        x = self._x
        v = self._v
        stop = self._stop
        hits = 0
        for _ in range(self._n):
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
        self._xv = xv
        self._pl = P
        self._x = x
        self._v = v
        self._stop = stop
        self.end_stop_hits += hits

