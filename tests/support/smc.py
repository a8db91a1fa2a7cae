"""Shared helpers of the model / observer / DOB / SMC tests (not a test module)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rtctl.core.params import HydraulicParams

RESOLUTION_M = 1e-5   # encoder count of configs/testbed.yaml (0.01 mm)


def make_params(**overrides: float) -> HydraulicParams:
    """HydraulicParams built by hand from configs/testbed.yaml's numbers (SI)."""
    ps, rho, cd = 100.01e5, 901.0, 0.61
    q_rated = 6.70e-3 / 60.0
    xv_rated, i_rated = 0.4e-3, 0.020
    values = dict(
        piston_area_m2=7.07e-4, discharge_coeff=cd,
        area_gradient_m=q_rated / (cd * xv_rated * math.sqrt(ps / rho)),
        spool_gain_m_per_a=xv_rated / i_rated, supply_pressure_pa=ps, density_kg_m3=rho,
        total_volume_m3=5.30e-5, mass_kg=3.37, bulk_modulus_pa=7e8, leakage_m5_per_n_s=2e-12,
        damping_n_s_per_m=300.0, spring_n_per_m=1000.0, rated_current_a=i_rated,
        spool_time_constant_s=2e-3, stroke_m=0.075)
    values.update(overrides)
    return HydraulicParams(**values)


def quantise(x_m: float, resolution_m: float = RESOLUTION_M) -> float:
    return math.floor(x_m / resolution_m + 0.5) * resolution_m


def kernel_trace(config_path: str, cycles: int = 1500) -> list[list[float]]:
    """Every controller kernel in closed loop on the exact-ZOH nominal model: one row per
    controller and cycle (the command, the terms, the innovation, the observer's states;
    NaN-padded to 16 columns).

    The shipped pid, smc-sob and smc-sdob, and smc-sdob with the other switching functions
    and with the paper's observer (square-root injection), each through a reset, a restart,
    a large bumpless start (d^ clipped to the margin) and periods of 0.5 and 2 x nominal; the
    first PID update comes without a reset. Deterministic: the same rows compiled or not.
    """
    import warnings
    from dataclasses import replace

    from rtctl.config import load_config
    from rtctl.controllers import Controller, make_controller
    from rtctl.controllers.smc import SmcSDOb
    from rtctl.controllers.model import third_order_model
    from rtctl.controllers.observer_gains import ObserverGains
    from rtctl.reference import RefSample, Sine
    from rtctl.studies.tuning import exact_zoh

    cfg = load_config(config_path)
    dt = 1.0 / cfg.loop.rate_hz
    lim = cfg.limits.current_limit_a
    res = cfg.encoder.resolution_m
    m = third_order_model(cfg.model)
    phi, gam = (a.tolist() for a in exact_zoh(m, dt))
    phi2, gam2 = (a.tolist() for a in exact_zoh(m, 2.0 * dt))
    phih, gamh = (a.tolist() for a in exact_zoh(m, 0.5 * dt))
    sdob = cfg.controllers["smc-sdob"]
    paper = ObserverGains("paper", 13.6, 3.11e4, 1.1e5, 3e4, 4, True)

    def shipped(name: str) -> Callable[[], Controller]:
        return lambda: make_controller(name, cfg.controllers, cfg.model, dt, lim)

    def sdob_with(**changes: Any) -> Callable[[], Controller]:
        return lambda: SmcSDOb(cfg.model, replace(sdob, **changes), dt, lim)

    makers = [shipped("pid"), shipped("smc-sob"), shipped("smc-sdob"),
              sdob_with(switching="sign"), sdob_with(switching="implicit"),
              sdob_with(switching="implicit", beta_m_s3=1e6), sdob_with(observer=paper)]
    sine = Sine(0.0375, 0.02, 0.5, 0.0, 1.0)
    rows: list[list[float]] = []
    for make in makers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # the paper gains' Eq. 22 warning
            ctl = make()
        ref = RefSample()
        x = [0.03, 0.0, 0.0]
        u = 0.0
        t = 0.0
        for k in range(cycles):
            h = 2.0 * dt if k % 97 == 5 else (0.5 * dt if k % 131 == 7 else dt)
            p, g = (phi2, gam2) if h > dt else ((phih, gamh) if h < dt else (phi, gam))
            d = m.k_u * u - 3000.0 * math.sin(7.0 * t)
            x = [p[i][0] * x[0] + p[i][1] * x[1] + p[i][2] * x[2] + g[i] * d for i in range(3)]
            t += h
            y = quantise(x[0], res)
            sine.sample(t, ref)
            if k == 0 and ctl.name != "pid":
                ctl.reset(ref, y, 1e-3)
            elif k == cycles // 3:
                ctl.restart(ref, y, 2e-4)
            elif k == 2 * cycles // 3:
                ctl.reset(ref, y, 0.015)
            uc = ctl.update(ref, y, u, h)
            inn = ctl.innovation_m()
            obs = getattr(ctl, "obs", None)
            extra = [] if obs is None else [obs.xi1, obs.xi2, obs.xi3, obs.z3, obs.u_f,
                                            obs.u_peak, obs.mu3]
            row = [uc, *ctl.terms(), math.nan if inn is None else inn, *extra]
            rows.append(row + [math.nan] * (16 - len(row)))
            u = min(max(uc, -lim), lim)
    return rows
