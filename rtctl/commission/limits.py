"""Every current, travel and time commissioning uses, derived from the rig's config
(docs/commissioning.md, "The numbers"). Symbols: K_v the model's velocity gain (piston speed
per ampere below the hydraulic mode), g_lo / g_hi the uncertainty set's flow-gain edges as
factors, b_max the set's largest |null bias|, i_c the safe action's hold clamp (the current
that "cannot slam the nozzle", docs/protocol.md), tau the spool lag, T the loop period,
w_n = sqrt(K_v k_i) the hold law's natural frequency."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.core.units import L_MIN, MA

PULSE_TRAVEL_M = 2e-3   # what the operator is asked to see: 1.3 deg of nozzle, 200 counts at 0.01 mm
PULSE_S = 0.2           # 100 spool time constants: the travel is the valve's steady speed, not its lag
LAG_TAUS = 3.0          # the spool reaches 95 % of a step in three time constants
SETTLE_PERIODS = 5.0    # a second-order loop settles in ~5 / w_n
JOG_SHARE = 0.25        # the jog's window: mid-stroke +- a quarter stroke, the middle half
COUNT_MARGIN = 3        # counts: quantisation (1) + noise on a difference (2)
# Bring-up drives no more than this share of the rating (5 mA on the test bed: at most 55 mm/s at
# the set's highest flow gain, 55 mm of stroke in the operator's ~1 s to the E-stop) while the
# wiring is not yet known; the device's own hold may use more (docs/protocol.md, its clamp).
BRING_UP_SHARE = 0.25


@dataclass(frozen=True, slots=True)
class Limits:
    """The commissioning figures (SI)."""

    period_s: float
    current_limit_a: float      # i_c: no step drives beyond it
    pulse_a: float              # i_p = travel / (g_lo K_v t_p): the pulse travels at least 2 mm on any rig of the set
    pulse_s: float
    velocity_gain_lo_m_s_per_a: float
    velocity_gain_hi_m_s_per_a: float
    bias_max_a: float
    home_timeout_s: float       # stroke / (g_lo K_v (i_c - b_max)) + 3 tau: the slowest rig's homing
    settle_s: float             # SETTLE_PERIODS / w_n (w_n at the set's slowest flow gain)
    average_s: float            # the null bias is averaged over as long again
    jog_window_m: float         # +- JOG_SHARE x stroke around mid-stroke
    position_tol_m: float       # COUNT_MARGIN counts
    stroke_m: float
    hold_gain_a_per_m: float
    hold_integral_a_per_m_s: float
    spring_current_a_per_m: float   # Ctl k / (Ap^2 K_v): the current that holds the spring's leakage drift, per metre


def derive(config) -> Limits:
    """The figures for `config` (rtctl.config.Config); ValueError if the pulse would exceed i_c."""
    from rtctl.controllers.model import third_order_model
    from rtctl.runtime.bounds import set_edges

    model, sa, stroke = config.model, config.limits.safe_action, config.plant.stroke_m
    kv = third_order_model(model).velocity_gain_m_s_per_a
    flow_lo, flow_hi = set_edges(config.uncertainty, "rated_flow_l_min", model.rated_flow_m3_s, L_MIN)
    g_lo, g_hi = flow_lo / model.rated_flow_m3_s, flow_hi / model.rated_flow_m3_s
    b_lo, b_hi = set_edges(config.uncertainty, "valve_null_bias_ma", model.valve_null_bias_a, MA)
    bias_max = max(abs(b_lo), abs(b_hi))
    i_c = min(sa.limit_a, BRING_UP_SHARE * model.rated_current_a)
    pulse = PULSE_TRAVEL_M / (g_lo * kv * PULSE_S)
    if not pulse < i_c or not bias_max < i_c:
        raise ValueError(f"the pulse ({pulse / MA:.3g} mA) or the null bias ({bias_max / MA:.3g} mA) of the set is "
                         f"not below the bring-up limit ({i_c / MA:.3g} mA: the hold clamp "
                         f"limits.hold_limit_share x rated, at most {BRING_UP_SHARE:g} x rated)")
    w_n = math.sqrt(g_lo * kv * sa.integral_a_per_m_s)
    return Limits(
        period_s=config.loop.period_s, current_limit_a=i_c, pulse_a=pulse, pulse_s=PULSE_S,
        velocity_gain_lo_m_s_per_a=g_lo * kv, velocity_gain_hi_m_s_per_a=g_hi * kv, bias_max_a=bias_max,
        home_timeout_s=stroke / (g_lo * kv * (i_c - bias_max)) + LAG_TAUS * config.plant.spool_time_constant_s,
        settle_s=SETTLE_PERIODS / w_n, average_s=SETTLE_PERIODS / w_n, jog_window_m=JOG_SHARE * stroke,
        position_tol_m=COUNT_MARGIN * config.encoder.resolution_m, stroke_m=stroke,
        hold_gain_a_per_m=sa.gain_a_per_m, hold_integral_a_per_m_s=sa.integral_a_per_m_s,
        spring_current_a_per_m=model.leakage_m5_per_n_s * model.spring_n_per_m / (model.piston_area_m2 ** 2 * kv))
