"""Control-oriented third-order model (docs/model.md section 2, corrected coefficients).

    x3' = -(a1 x1 + a2 x2 + a3 x3) + k_u u + d,   x1 = x, x2 = x', x3 = x''

This module is the one place a1, a2, a3 and k_u are computed from `HydraulicParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.core.params import HydraulicParams

__all__ = ["ThirdOrderModel", "third_order_model", "disturbance_m_s3"]


@dataclass(frozen=True, slots=True)
class ThirdOrderModel:
    """Coefficients of x3' = -a1 x1 - a2 x2 - a3 x3 + k_u u + d (SI)."""

    a1: float   # 1/s^3
    a2: float   # 1/s^2
    a3: float   # 1/s
    k_u: float  # m/s^3 per A of valve current

    @property
    def omega_h_rad_s(self) -> float:
        """Natural frequency of the quadratic factor, ~sqrt(a2)."""
        return math.sqrt(self.a2)

    @property
    def velocity_gain_m_s_per_a(self) -> float:
        """Steady piston speed per ampere, k_u / a2 (a1 ~ 0)."""
        return self.k_u / self.a2


def third_order_model(p: HydraulicParams, load_pressure_pa: float = 0.0) -> ThirdOrderModel:
    """a1..a3 and k_u of docs/model.md section 2.

    `k_u` is evaluated at the load pressure given (default P_L = 0, the nominal
    choice: P_L is not measured) for a spool moving in the positive direction.
    """
    c = p.capacitance_gain_pa_per_m3           # 4 beta_e / Vt, Pa/m^3
    m = p.mass_kg
    ctl = p.leakage_m5_per_n_s
    a1 = c * ctl * p.spring_n_per_m / m                       # the paper drops k here
    a2 = (p.spring_n_per_m / m + c * p.piston_area_m2 ** 2 / m
          + c * ctl * p.damping_n_s_per_m / m)
    a3 = p.damping_n_s_per_m / m + c * ctl
    dp = max(p.supply_pressure_pa - load_pressure_pa, 0.0)
    k_u = (c * p.discharge_coeff * p.piston_area_m2 * p.area_gradient_m * p.spool_gain_m_per_a
           / m * math.sqrt(dp / p.density_kg_m3))
    return ThirdOrderModel(a1=a1, a2=a2, a3=a3, k_u=k_u)


def disturbance_m_s3(p: HydraulicParams, force_n: float, force_rate_n_s: float) -> float:
    """d(t) of docs/model.md 2 for a load force F_d (> 0 opposes positive travel): enters x3' with +."""
    c = p.capacitance_gain_pa_per_m3
    return -(c * p.leakage_m5_per_n_s * force_n + force_rate_n_s) / p.mass_kg
