"""The plant's own kernel (rtctl.hil.plant.hydraulics.advance) on many short segments of a log.

A fit evaluates the model for several parameter sets (the point and its finite-difference
neighbours) on every segment of a log. One compiled loop (`_shoot`) over candidates x segments
x periods calls the plant's `advance` with each candidate's coefficient array, built by the
plant's own `coefficients` at the fit's sub-step: the law is the plant's, not a copy (the spool
lag by its exact solution per sub-step, RK4 for the rest, |P_L| <= Ps, the seal friction). The
segments are cut STOP_MARGIN_M away from the end stops, so the end-stop logic stays idle unless
a candidate drives the piston far off the logged motion (it then stops there, as the plant would).
`tests/test_identify_simulate.py` checks it against `Plant.step` on the same inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rtctl.core.jit import kernel
from rtctl.core.params import HydraulicParams
from rtctl.hil.plant.hydraulics import (N_COEF, N_STATE, PL, STOP, V, X, XV, advance,
                                        coefficients, set_substep)


def _lag(xt: np.ndarray, e: float, xv: np.ndarray) -> None:
    """xv[k] = the first-order lag's output at the start of period k, from rest, for targets xt."""
    s = 0.0
    for k in range(xt.shape[0]):
        xv[k] = s
        s = xt[k] + (s - xt[k]) * e


def spool_positions(params: HydraulicParams, u_a: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(spool position at the start of each period, its target over that period), from rest.

    With the current held over a period the lag's exact solution is a first-order
    recursion, xv[k+1] = xt[k] + (xv[k] - xt[k]) exp(-T / tau_v), i.e. an IIR filter.
    """
    i_max = params.rated_current_a
    xt = params.spool_gain_m_per_a * np.clip(u_a + params.valve_null_bias_a, -i_max, i_max)
    xv = np.empty_like(xt)
    e = math.exp(-period_s / params.spool_time_constant_s) if params.spool_time_constant_s > 0.0 else 0.0
    _lag(xt, e, xv)
    return xv, xt


@kernel
def _shoot(coef: np.ndarray, u_a: np.ndarray, starts: np.ndarray, xv0: np.ndarray, P0: np.ndarray,
           v0: np.ndarray, x0: np.ndarray, substeps: int, out: np.ndarray) -> None:
    """out[m, j, k] = the position of candidate m (coefficient row coef[m]) k periods into
    segment j, which starts at row starts[j] of the current u_a in state (xv0, P0, x0, v0)[m, j]."""
    s = np.empty(N_STATE)
    for m in range(coef.shape[0]):
        c = coef[m]
        for j in range(starts.shape[0]):
            s[XV] = xv0[m, j]
            s[PL] = P0[m, j]
            s[X] = x0[j]
            s[V] = v0[m, j]
            s[STOP] = 0.0
            out[m, j, 0] = x0[j]
            a = starts[j]
            for k in range(out.shape[2] - 1):
                advance(s, c, u_a[a + k], 0.0, substeps)
                out[m, j, k + 1] = s[X]


def simulate_segments(candidates: Sequence[HydraulicParams], u_a: np.ndarray, starts: np.ndarray,
                      length: int, x0_m: np.ndarray, period_s: float, substeps: int) -> np.ndarray:
    """Positions (candidates x segments x length + 1) of segments starting at rows `starts`.

    Each segment starts at x0_m (one per segment) with the spool where the log's current
    history put it, and the load pressure and velocity at their quasi-static values for that
    spool (dP_L/dt = 0, no acceleration): the piston of a stiff hydraulic servo moves at
    the speed the valve's flow sets. Row k of a segment is the position after k periods.
    """
    M, S = len(candidates), len(starts)
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    x0 = np.ascontiguousarray(x0_m, dtype=float)
    u = np.ascontiguousarray(u_a, dtype=float)
    if S and int(starts.max()) + length > len(u):
        raise ValueError("a segment runs past the end of the log")
    coef = np.empty((M, N_COEF))
    xv0 = np.empty((M, S))
    for m, p in enumerate(candidates):
        coef[m] = coefficients(p)
        set_substep(coef[m], period_s / substeps, p.spool_time_constant_s)
        xv0[m] = spool_positions(p, u, period_s)[0][starts]
    P0, v0 = quasi_static(candidates, xv0, x0)
    out = np.empty((M, S, length + 1))
    _shoot(coef, u, starts, xv0, P0, v0, x0, int(substeps), out)
    return out


def quasi_static(candidates: Sequence[HydraulicParams], xv0: np.ndarray,
                  x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_L, v), (candidates x segments), with v = (Q(xv, P) - Ctl P) / Ap and
    Ap P = k x + b v + F_friction(v), by fixed-point iteration from rest."""
    col = lambda f: np.array([[f(p)] for p in candidates], dtype=float)  # noqa: E731 - one row per candidate
    ps = col(lambda p: p.supply_pressure_pa)
    ap = col(lambda p: p.piston_area_m2)
    kq = col(lambda p: p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3))
    ctl = col(lambda p: p.leakage_m5_per_n_s)
    mass = col(lambda p: p.mass_kg)
    k = col(lambda p: p.spring_n_per_m)
    b = col(lambda p: p.damping_n_s_per_m)
    fc_m = col(lambda p: p.coulomb_friction_n) / mass
    dfs_m = col(lambda p: p.static_friction_n - p.coulomb_friction_n) / mass
    inv_vst2 = col(lambda p: 1.0 / p.stribeck_velocity_m_s ** 2)
    vs2 = col(lambda p: p.friction_smoothing_m_s ** 2)
    P = np.zeros(xv0.shape)
    v = np.zeros(xv0.shape)
    for _ in range(4):
        a = np.where(xv0 >= 0.0, ps - P, ps + P)
        v = (kq * xv0 * np.sqrt(np.maximum(a, 0.0)) - ctl * P) / ap
        vv = v * v
        seal = (fc_m + dfs_m / (1.0 + vv * inv_vst2)) * v / np.sqrt(vv + vs2)
        P = (k * x + b * v + mass * seal) / ap
    return np.clip(P, -ps, ps), v
