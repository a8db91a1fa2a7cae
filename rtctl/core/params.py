"""Physical parameters of the electro-hydraulic servo, in SI units.

The same dataclass describes the simulated plant (the truth) and the
controllers' nominal model (what they believe); the config fills both. It sits
at the bottom of the house (docs/architecture.md): the controllers and the
simulator both import it, it imports neither. The rates an integrator of these
parameters must resolve (and so the sub-step bound the config checks) are facts
of the parameters, so they live here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.core.units import MS

# RK4 sub-step as a fraction of 1/|lambda_max|: |lambda| h = 0.3 keeps RK4's
# amplitude and phase error per sub-step near 1e-5 on the hydraulic mode.
RK4_SUBSTEP_FRACTION = 0.3
# The friction's slope at v = 0 is a real, decaying eigenvalue: |lambda| h <= 1 keeps RK4
# (stable to 2.78 on the negative real axis) accurate there without shrinking the
# sub-step for the default friction.
RK4_FRICTION_SUBSTEP_FRACTION = 1.0
# A parameter set that needs more RK4 sub-steps than this per control period is refused:
# the test bed needs 12 at 1 kHz; at ~4 us per sub-step (CPython) 1000 bounds a simulated
# second at 1 kHz to ~4 s of CPU.
MAX_SUBSTEPS_PER_PERIOD = 1000


@dataclass(frozen=True, slots=True)
class HydraulicParams:
    """Servo valve + symmetric cylinder + nozzle (docs/model.md section 1)."""

    piston_area_m2: float          # Ap
    discharge_coeff: float         # Cd
    area_gradient_m: float         # w, orifice area per metre of spool travel
    spool_gain_m_per_a: float      # Kv
    supply_pressure_pa: float      # Ps
    density_kg_m3: float           # rho
    total_volume_m3: float         # Vt
    mass_kg: float                 # m
    bulk_modulus_pa: float         # beta_e
    leakage_m5_per_n_s: float      # Ctl
    damping_n_s_per_m: float       # b
    spring_n_per_m: float          # k
    rated_current_a: float         # i_rated, the valve saturates beyond it
    spool_time_constant_s: float   # tau_v
    stroke_m: float                # end stops at 0 and stroke
    # Where a real rig differs from the ideal valve and cylinder (docs in configs/testbed.yaml):
    valve_null_bias_a: float = 0.0       # current offset at which the spool is centred (the valve's null)
    coulomb_friction_n: float = 0.0      # seal friction while sliding, Fc
    static_friction_n: float = 0.0       # breakaway friction Fs >= Fc, falling to Fc (Stribeck)
    stribeck_velocity_m_s: float = 5e-3  # speed over which Fs falls to Fc
    friction_smoothing_m_s: float = 2e-3  # width of the smooth sign: friction ~ Fs v / vs for |v| << vs

    def check(self) -> None:
        """ValueError (one line) unless every parameter is in its physical domain."""
        for name in ("piston_area_m2", "discharge_coeff", "area_gradient_m",
                     "spool_gain_m_per_a", "supply_pressure_pa", "density_kg_m3",
                     "total_volume_m3", "mass_kg", "bulk_modulus_pa",
                     "rated_current_a", "stroke_m", "stribeck_velocity_m_s", "friction_smoothing_m_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"HydraulicParams.{name} must be > 0")
        for name in ("leakage_m5_per_n_s", "damping_n_s_per_m", "spring_n_per_m",
                     "spool_time_constant_s", "coulomb_friction_n", "static_friction_n"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"HydraulicParams.{name} must be >= 0")
        if self.static_friction_n < self.coulomb_friction_n:
            raise ValueError("HydraulicParams.static_friction_n must be >= coulomb_friction_n")

    @property
    def capacitance_gain_pa_per_m3(self) -> float:
        """4 beta_e / Vt: load-pressure rise per unit of compressed oil volume."""
        return 4.0 * self.bulk_modulus_pa / self.total_volume_m3

    @property
    def fastest_rate_rad_s(self) -> float:
        """Upper bound (rad/s) on the eigenvalue moduli of the (P_L, x, v) part.

        Sum of the hydraulic frequency, the mechanical rates and the valve's
        flow-pressure damping at rated opening and P_L = 0 (Kc = Q_rated / 2 Ps).
        The spool lag is solved exactly and does not limit an integrator's sub-step.
        """
        kc = self.rated_flow_m3_s / (2.0 * self.supply_pressure_pa)
        return (self.hydraulic_natural_freq_rad_s + self.damping_n_s_per_m / self.mass_kg
                + math.sqrt(self.spring_n_per_m / self.mass_kg)
                + self.capacitance_gain_pa_per_m3 * (self.leakage_m5_per_n_s + kc))

    @property
    def friction_rate_1_s(self) -> float:
        """Largest rate (1/s) of the velocity's own decay: (b + dF_friction/dv at v = 0) / m."""
        slope = self.static_friction_n / self.friction_smoothing_m_s
        return (self.damping_n_s_per_m + slope) / self.mass_kg

    def rk4_substep_s(self) -> float:
        """The RK4 sub-step (s) the simulated plant takes for these parameters."""
        h = RK4_SUBSTEP_FRACTION / self.fastest_rate_rad_s
        if self.static_friction_n > 0.0 or self.coulomb_friction_n > 0.0:
            h = min(h, RK4_FRICTION_SUBSTEP_FRACTION / self.friction_rate_1_s)
        return h

    @property
    def rated_flow_m3_s(self) -> float:
        """No-load flow at rated current (P_L = 0)."""
        xv = self.spool_gain_m_per_a * self.rated_current_a
        return self.discharge_coeff * self.area_gradient_m * xv * math.sqrt(
            self.supply_pressure_pa / self.density_kg_m3)

    @property
    def max_speed_m_s(self) -> float:
        """No-load piston speed at rated flow."""
        return self.rated_flow_m3_s / self.piston_area_m2

    def seal_friction_n(self, v_m_s: float) -> float:
        """Seal friction opposing velocity v: (Fc + (Fs - Fc) / (1 + (v/vst)^2)) * smooth sign(v).

        The smooth sign v / sqrt(v^2 + vs^2) keeps the model an ODE (no stick state), so the
        plant can be checked against a stiff integrator; viscous friction is the damping b.
        """
        vst = self.stribeck_velocity_m_s
        level = (self.coulomb_friction_n
                 + (self.static_friction_n - self.coulomb_friction_n) / (1.0 + (v_m_s / vst) ** 2))
        return level * v_m_s / math.sqrt(v_m_s * v_m_s + self.friction_smoothing_m_s ** 2)

    @property
    def hydraulic_natural_freq_rad_s(self) -> float:
        """omega_h = sqrt(4 beta_e Ap^2 / (Vt m))."""
        return math.sqrt(self.capacitance_gain_pa_per_m3 * self.piston_area_m2 ** 2 / self.mass_kg)


@dataclass(frozen=True, slots=True)
class EncoderParams:
    """Piston position sensor."""

    resolution_m: float
    noise_std_m: float = 0.0
    delay_samples: int = 0
    seed: int = 0


@dataclass(frozen=True, slots=True)
class DisturbanceParams:
    """Water-flow force on the nozzle: constant + slow sine + band-limited turbulence.

    F_d > 0 opposes positive piston travel (it enters m v' = Ap P_L - b v - k x - F_d).
    """

    constant_n: float = 0.0
    sine_amplitude_n: float = 0.0
    sine_frequency_hz: float = 0.0
    turbulence_rms_n: float = 0.0
    turbulence_bandwidth_hz: float = 1.0
    step_n: float = 0.0            # extra force step (disturbance-step scenario)
    step_time_s: float = 0.0
    step_duration_s: float = math.inf   # finite: an impulse, the step gone again after this long
    seed: int = 0


def check_substeps(params: HydraulicParams, period_s: float) -> None:
    """ValueError (one line) unless a plant of `params` can be stepped by `period_s` within
    MAX_SUBSTEPS_PER_PERIOD RK4 sub-steps."""
    params.check()
    n = max(1.0, math.ceil(period_s / params.rk4_substep_s() - 1e-9))
    if n > MAX_SUBSTEPS_PER_PERIOD:
        raise ValueError(f"needs {n:.3g} RK4 sub-steps per {period_s / MS:g} ms "
                         f"period (at most {MAX_SUBSTEPS_PER_PERIOD}): its fastest mode is "
                         f"{params.fastest_rate_rad_s:.3g} rad/s; check bulk_modulus_pa, total_volume_m3, mass_kg")
