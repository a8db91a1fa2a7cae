"""Physical parameters of the electro-hydraulic servo, in SI units.

The same dataclass describes the simulated plant (the truth) and the
controllers' nominal model (what they believe); the config fills both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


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
        return math.sqrt(4.0 * self.bulk_modulus_pa * self.piston_area_m2 ** 2
                         / (self.total_volume_m3 * self.mass_kg))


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
    seed: int = 0
