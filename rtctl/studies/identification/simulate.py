"""The plant's ODE (rtctl.hil.plant.hydraulics) on many short segments of a log at once, in numpy.

A fit evaluates the model for several parameter sets (the point and its finite-difference
neighbours) on every segment of a log; the time loop is sequential, so all of them are
stepped together as one (candidates x segments) array. The integration is the plant's:
the spool lag advanced by its exact solution under a current held over each period, the
load pressure, position and velocity by RK4 sub-steps, |P_L| <= Ps, the same smooth seal
friction. There are no end stops: segments near them are not used (see `fit`).
`tests/test_identify_simulate.py` checks it against `Plant.step` on the same inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rtctl.core.params import HydraulicParams
from rtctl.hil.plant.hydraulics import Plant


def plant_substeps(params: HydraulicParams, period_s: float) -> int:
    """The RK4 sub-steps per period that `Plant` uses for these parameters (its own rule)."""
    probe = Plant(params, 0.5 * params.stroke_m)
    probe.step(0.0, 0.0, period_s)
    return probe.substeps_per_step


def _expand(values: Sequence[float], per: int) -> np.ndarray:
    """One value per candidate -> one per (candidate, segment), flat: numpy's per-call cost on
    small arrays is lowest for contiguous 1-D operands (no broadcasting)."""
    return np.repeat(np.asarray(values, dtype=float), per)


def spool_positions(params: HydraulicParams, u_a: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(spool position at the start of each period, its target over that period), from rest.

    With the current held over a period the lag's exact solution is a first-order
    recursion, xv[k+1] = xt[k] + (xv[k] - xt[k]) exp(-T / tau_v), i.e. an IIR filter.
    """
    i_max = params.rated_current_a
    xt = params.spool_gain_m_per_a * np.clip(u_a + params.valve_null_bias_a, -i_max, i_max)
    xv = np.empty_like(xt)
    e = math.exp(-period_s / params.spool_time_constant_s) if params.spool_time_constant_s > 0.0 else 0.0
    s = 0.0
    for k, target in enumerate(xt.tolist()):   # ~10 ms for a 30 s log; no scipy.signal import
        xv[k] = s
        s = target + (s - target) * e
    return xv, xt


def simulate_segments(candidates: Sequence[HydraulicParams], u_a: np.ndarray, starts: np.ndarray,
                      length: int, x0_m: np.ndarray, period_s: float, substeps: int) -> np.ndarray:
    """Positions (candidates x segments x length + 1) of segments starting at rows `starts`.

    Each segment starts at x0_m (one per segment) with the spool where the log's current
    history put it, and the load pressure and velocity at their quasi-static values for that
    spool (dP_L/dt = 0, no acceleration): the piston of a stiff hydraulic servo moves at
    the speed the valve's flow sets. Row k of a segment is the position after k periods.
    """
    M, S = len(candidates), len(starts)
    xv_all, xt_all = _segment_spools(candidates, u_a, starts, length, period_s)
    chain = _Chain(candidates, S, period_s / substeps)
    x = np.tile(np.asarray(x0_m, dtype=float), M)
    P, v = chain.quasi_static(xv_all[:, 0], x)
    out = chain.integrate(xv_all, xt_all, x, P, v, substeps)
    return out.T.reshape(M, S, length + 1)


def _segment_spools(candidates: Sequence[HydraulicParams], u_a: np.ndarray, starts: np.ndarray,
                    length: int, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(spool position at the start of each period, its target), (candidates * segments, length)."""
    M, S = len(candidates), len(starts)
    idx = starts[None, :] + np.arange(length)[:, None]          # (length, S)
    xv_all = np.empty((M, S, length))
    xt_all = np.empty((M, S, length))
    for m, p in enumerate(candidates):
        xv, xt = spool_positions(p, u_a, period_s)
        xv_all[m] = xv[idx].T
        xt_all[m] = xt[idx].T
    return xv_all.reshape(M * S, length), xt_all.reshape(M * S, length)


class _Chain:
    """The pressure-position-velocity chain of every (candidate, segment), one entry each:
    its per-candidate constants, its derivatives and its integration (as `Plant.step`)."""

    def __init__(self, candidates: Sequence[HydraulicParams], segments: int, h_s: float) -> None:
        col = lambda f: _expand([f(p) for p in candidates], segments)  # noqa: E731 - per-candidate constants
        cp = col(lambda p: p.capacitance_gain_pa_per_m3)
        self.kq = col(lambda p: p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3))
        self.ps = col(lambda p: p.supply_pressure_pa)
        self.ap = col(lambda p: p.piston_area_m2)
        self.ctl = col(lambda p: p.leakage_m5_per_n_s)
        self.mass = col(lambda p: p.mass_kg)
        self.b = col(lambda p: p.damping_n_s_per_m)
        self.k = col(lambda p: p.spring_n_per_m)
        fc = col(lambda p: p.coulomb_friction_n)
        dfs = col(lambda p: p.static_friction_n - p.coulomb_friction_n)
        self.inv_vst2 = col(lambda p: 1.0 / p.stribeck_velocity_m_s ** 2)
        self.vs2 = col(lambda p: p.friction_smoothing_m_s ** 2)
        self.friction = any(p.coulomb_friction_n > 0.0 or p.static_friction_n > 0.0 for p in candidates)
        self.cq, self.cpap, self.cpctl = cp * self.kq, cp * self.ap, cp * self.ctl
        self.apm, self.bm, self.km = self.ap / self.mass, self.b / self.mass, self.k / self.mass
        self.fc_m, self.dfs_m = fc / self.mass, dfs / self.mass
        self.h = h_s
        tau = col(lambda p: p.spool_time_constant_s)
        self.e_sub = np.exp(-h_s / np.where(tau > 0.0, tau, 1.0)) * (tau > 0.0)
        self.e_half = np.exp(-0.5 * h_s / np.where(tau > 0.0, tau, 1.0)) * (tau > 0.0)

    def seal(self, v: np.ndarray) -> np.ndarray:
        """The smooth seal friction per unit mass."""
        vv = v * v
        return (self.fc_m + self.dfs_m / (1.0 + vv * self.inv_vst2)) * v / np.sqrt(vv + self.vs2)

    def quasi_static(self, xv0: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P_L, v) with v = (Q(xv, P) - Ctl P) / Ap and Ap P = k x + b v + F_friction(v)."""
        ps, ap = self.ps, self.ap
        P = np.zeros(x.size)
        v = np.zeros(x.size)
        for _ in range(4):
            a = np.where(xv0 >= 0.0, ps - P, ps + P)
            v = (self.kq * xv0 * np.sqrt(np.maximum(a, 0.0)) - self.ctl * P) / ap
            P = (self.k * x + self.b * v + self.mass * self.seal(v)) / ap
        return np.clip(P, -ps, ps), v

    def integrate(self, xv_all: np.ndarray, xt_all: np.ndarray, x: np.ndarray, P: np.ndarray,
                  v: np.ndarray, substeps: int) -> np.ndarray:
        """Positions (length + 1, entries): RK4 sub-steps, the spool by its exact lag."""
        length = xv_all.shape[1]
        ps, cq, cpap, cpctl = self.ps, self.cq, self.cpap, self.cpctl
        apm, bm, km, friction, seal = self.apm, self.bm, self.km, self.friction, self.seal
        e_sub, e_half, h = self.e_sub, self.e_half, self.h
        out = np.empty((length + 1, x.size))
        out[0] = x
        h2, h6 = 0.5 * h, h / 6.0
        sqrt, maximum, where = np.sqrt, np.maximum, np.where

        def dp(xs: np.ndarray, P: np.ndarray, v: np.ndarray) -> np.ndarray:
            a = where(xs >= 0.0, ps - P, ps + P)
            return cq * xs * sqrt(maximum(a, 0.0)) - cpap * v - cpctl * P

        def dv(P: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
            acc = apm * P - bm * v - km * x
            return acc - seal(v) if friction else acc

        for n in range(length):
            xt = xt_all[:, n]
            d = xv_all[:, n] - xt
            for _ in range(substeps):
                xa = xt + d
                xm = xt + d * e_half
                d = d * e_sub
                xe = xt + d
                k1p = dp(xa, P, v)
                k1v = dv(P, x, v)
                P2, x2, v2 = P + h2 * k1p, x + h2 * v, v + h2 * k1v
                k2p = dp(xm, P2, v2)
                k2v = dv(P2, x2, v2)
                P3, x3, v3 = P + h2 * k2p, x + h2 * v2, v + h2 * k2v
                k3p = dp(xm, P3, v3)
                k3v = dv(P3, x3, v3)
                P4, x4, v4 = P + h * k3p, x + h * v3, v + h * k3v
                k4p = dp(xe, P4, v4)
                k4v = dv(P4, x4, v4)
                P = P + h6 * (k1p + 2.0 * (k2p + k3p) + k4p)
                x = x + h6 * (v + 2.0 * (v2 + v3) + v4)
                v = v + h6 * (k1v + 2.0 * (k2v + k3v) + k4v)
                P = maximum(np.minimum(P, ps), -ps)   # |P_L| <= Ps, as in Plant
            out[n + 1] = x
        return out
