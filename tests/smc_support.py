"""Shared helpers of the model / observer / DOB / SMC tests (not a test module)."""

from __future__ import annotations

import math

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
