"""The input checks' thresholds, derived from the model, the uncertainty set and the envelope.

No threshold here is a count or a guess: each is what the rig can physically do at the
worst edge of the set (`uncertainty:`) inside the envelope (`envelope:`), plus the few
physical inputs of the `safety:` section (a motion budget, sigmas of encoder noise, a travel
in counts, the DSP's watchdog). docs/safety.md has the table with the test bed's numbers.

Symbols: Ap piston area, Ps supply pressure, Qr rated flow (at Ps, rated current i_r), Ctl
leakage, beta bulk modulus, Vt oil volume, tau_v spool lag, Fs breakaway friction, k spring,
b damping; `_hi` / `_lo` the set's high / low edge of a parameter around the model's value
(a parameter the set leaves out stays at the model's). Loads as shares of the stall force
Ap Ps: F_L sustained (envelope.load_share), dF a sudden change (load_step_share),
F_max = max(F_L, dF). db = envelope.null_bias_error_ma (how far the rig's null may lie
from the model's), db_set the set's; null = the model's null current (-valve_null_bias).

* jump: a reading may move by  v_top dt + 2 dF / K_lo + k sigma_hi sqrt(2) + 1 count,
  v_top = (Qr_hi sqrt((Ps_hi + P_a) / Ps) + Ctl_hi P_a) / Ap with the assisting load
  P_a = F_max / Ap, K_lo = 4 beta_lo Ap^2 / Vt (the oil column's stiffness; a step dF moves
  the piston up to 2 dF / K dynamically), dt the device time between the samples.
* clock: a new frame's device time must advance, by no more than the host saw between the two
  frames' arrivals plus host_stall + 2 periods (at most half the wire's 0.655 s time field, so
  that a step back, read as a near-full wrap, is always told apart).
* frozen: the current must demand motion no load or bias of the envelope can hold still:
  |u - null| above i_hold = db + Ctl_hi P_h / g_lo, P_h = (F_L + Fs_hi) / Ap,
  g_lo = Qr_lo sqrt((Ps_lo - P_h) / Ps) / i_r. Such a current guarantees the speed
  v_g(u) = (g_lo (min(|u - null|, i_r) - db) - Ctl_hi P_h) / Ap; the check trips once the
  guaranteed travel (integrated after the lag 3 tau_hi + delay_hi) reaches
  n counts + k sigma_hi sqrt(2) and the reading has not moved. When v_g at the current
  limit is <= 0 the valve cannot move a loaded piston at the set's worst corner at all:
  the check cannot fire (`freeze_possible` False) and the runaway tracking bound is what
  catches a frozen encoder during a move.
* blind time (stale feedback, missed periods): the held current moves the piston at most
  v_b(u) = g_hi min(|u - null| + db, i_r) / Ap, g_hi = Qr_hi sqrt((Ps_hi + P_a) / Ps) / i_r;
  the loop may stay blind for t_b(u) = max(host_stall, min(budget / v_b(u), watchdog)).
* runaway, valve-limited move: with the current d towards the reference the slowest rig of
  the set moves at v_m(d) = (g_m (min(d, i_r) - db_set) - Ctl_hi P_m) / Ap,
  g_m = Qr_lo sqrt((Ps_lo - P_m) / Ps) / i_r, P_m = (Fs_hi + k_hi stroke + b_hi v_nom) / Ap
  (the rig's own forces): a move that keeps up with the integral of v_m, less the lag and
  the noise, is the valve's limit, not a runaway.
* runaway, departure: while the current pushes one way beyond db (so its sign is the true one
  whatever the null's error) and has not eased by more than db, the piston may run away from
  the reference by at most v_away t + 2 dF / K_lo + k sigma_hi sqrt(2) + 2 counts after the lag,
  v_away = Ctl_hi dF / Ap^2: what a load step leaks past the current that held the old load.
  Faster, the current drives it away (a sign error) or the valve does not obey (stuck). The
  distance is the lesser of the piston's own motion away and the error's growth (a reference
  moving the same way is no departure).
* runaway, tracking floor: `runaway_error_floor_mm` + e_L, e_L = Ctl_hi F_max / Ap^2 x lag, the
  deflection the envelope's largest load change leaks past a follower with the tracking
  bound's lag (`runaway_error_lag_ms`, the PID's position-loop time constant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.config import Config, SafetyConfig, UncertaintySet
from rtctl.config.envelope import OperatingEnvelope, set_null_bias_error_a
from rtctl.core.params import EncoderParams, HydraulicParams
from rtctl.core.units import BAR, L_MIN, MA, MM, MS
from rtctl.drivers.wire.protocol import FEEDBACK

# The feedback's device-time field wraps after this long (drivers/wire/protocol.py).
_TIME_FIELD = FEEDBACK.field("time")
TIME_WRAP_S = (_TIME_FIELD.mask + 1) * _TIME_FIELD.scale

__all__ = ["SafetyBounds", "set_edges"]

_LAG_TAUS = 3.0     # the spool reaches 95 % of a step of current in 3 time constants


def set_edges(u: UncertaintySet, name: str, nominal: float, unit: float) -> tuple[float, float]:
    """(low, high) SI value of the set's parameter `name` around the model's `nominal` (SI);
    `unit` converts the key's unit to SI. Left out of the set: the nominal value."""
    for r in u.ranges:
        if r.name == name:
            if r.kind == "factor":
                return r.low * nominal, r.high * nominal
            return r.low * unit, r.high * unit
    return nominal, nominal


@dataclass(frozen=True, slots=True)
class SafetyBounds:
    """The derived thresholds (SI) and the speed bounds the checks evaluate per cycle."""

    period_s: float
    null_a: float                # the model's null current: -valve_null_bias
    rated_a: float               # the valve saturates beyond it
    bias_error_a: float          # db (envelope)
    count_m: float               # one encoder count
    noise_m: float               # k sigma_hi sqrt(2): noise on the difference of two readings
    # jump and clock
    top_speed_m_s: float         # v_top
    compliance_m: float          # 2 dF / K_lo
    clock_slack_s: float         # host_stall + 2 periods, at most half the time field's wrap
    # frozen
    hold_current_a: float        # i_hold (may exceed the current limit)
    freeze_gain_m_s_per_a: float  # g_lo / Ap
    freeze_drain_m_s: float      # Ctl_hi P_h / Ap
    freeze_lag_s: float
    freeze_travel_m: float
    freeze_possible: bool
    # blind time
    blind_gain_m_s_per_a: float  # g_hi / Ap
    budget_m: float
    stall_floor_s: float         # host_stall
    watchdog_s: float
    # runaway: valve-limited move
    move_gain_m_s_per_a: float   # g_m / Ap
    move_drain_m_s: float
    move_bias_a: float           # db_set
    move_lag_s: float
    move_margin_m: float
    # runaway: the current driving the piston away from the reference
    away_speed_m_s: float        # v_away: what a load step leaks past the current that held the old load
    away_margin_m: float
    # runaway: tracking floor
    load_error_m: float          # e_L: the deflection the envelope's load change leaves a sane follower

    @classmethod
    def from_config(cls, config: Config, period_s: float, safety: SafetyConfig | None = None) -> SafetyBounds:
        return cls.derive(config.model, config.uncertainty, config.envelope, config.encoder, period_s,
                          safety if safety is not None else config.safety, config.limits.current_limit_a)

    @classmethod
    def derive(cls, model: HydraulicParams, uncertainty: UncertaintySet, envelope: OperatingEnvelope,
               encoder: EncoderParams, period_s: float, safety: SafetyConfig,
               current_limit_a: float) -> SafetyBounds:
        """The bounds of the module's docstring for a loop of period `period_s`."""
        m, u = model, uncertainty
        ap, ps, qr, ir = m.piston_area_m2, m.supply_pressure_pa, m.rated_flow_m3_s, m.rated_current_a
        q_lo, q_hi = set_edges(u, "rated_flow_l_min", qr, L_MIN)
        ps_lo, ps_hi = set_edges(u, "supply_pressure_bar", ps, BAR)
        ctl_hi = set_edges(u, "leakage_m5_per_n_s", m.leakage_m5_per_n_s, 1.0)[1]
        beta_lo = set_edges(u, "bulk_modulus_pa", m.bulk_modulus_pa, 1.0)[0]
        tau_hi = set_edges(u, "spool_time_constant_ms", m.spool_time_constant_s, MS)[1]
        fc, fs = m.coulomb_friction_n, m.static_friction_n
        fc_hi = set_edges(u, "coulomb_friction_n", fc, 1.0)[1]
        fs_hi = fs * fc_hi / fc if fc > 0.0 else fs
        k_hi = set_edges(u, "spring_n_per_m", m.spring_n_per_m, 1.0)[1]
        b_hi = set_edges(u, "damping_n_s_per_m", m.damping_n_s_per_m, 1.0)[1]
        sigma_hi = set_edges(u, "noise_std_mm", encoder.noise_std_m, MM)[1]
        delay_hi = set_edges(u, "delay_samples", float(encoder.delay_samples), 1.0)[1]
        stall = ap * ps
        f_load, f_step = envelope.load_share * stall, envelope.load_step_share * stall
        noise = safety.noise_sigmas * sigma_hi * math.sqrt(2.0)
        db = envelope.null_bias_error_a
        # an assisting load: the orifice sees Ps + P_a, the leak passes Ctl P_a the same way
        p_a = min(max(f_load, f_step) / ap, ps_hi)
        flow_assist = q_hi * math.sqrt((ps_hi + p_a) / ps)
        # the worst corner holding a load: Ps_lo - P_h across the orifice, Ctl_hi P_h leaking
        p_h = (f_load + fs_hi) / ap
        g_lo = q_lo * math.sqrt(max(ps_lo - p_h, 0.0) / ps) / ir
        hold = db + ctl_hi * p_h / g_lo if g_lo > 0.0 else math.inf
        lag = _LAG_TAUS * tau_hi + delay_hi * period_s
        v_freeze_max = (g_lo * (min(current_limit_a, ir) - db) - ctl_hi * p_h) / ap
        # the slowest rig of the set against its own forces only (friction, spring, damping)
        p_m = min((fs_hi + k_hi * m.stroke_m + b_hi * m.max_speed_m_s) / ap, ps_lo)
        g_m = q_lo * math.sqrt((ps_lo - p_m) / ps) / ir
        return cls(
            period_s=period_s, null_a=-m.valve_null_bias_a, rated_a=ir, bias_error_a=db,
            count_m=encoder.resolution_m, noise_m=noise,
            top_speed_m_s=(flow_assist + ctl_hi * p_a) / ap,
            compliance_m=2.0 * f_step * m.total_volume_m3 / (4.0 * beta_lo * ap * ap),
            clock_slack_s=min(envelope.host_stall_s + 2.0 * period_s, 0.5 * TIME_WRAP_S),
            hold_current_a=hold, freeze_gain_m_s_per_a=g_lo / ap, freeze_drain_m_s=ctl_hi * p_h / ap,
            freeze_lag_s=lag, freeze_travel_m=safety.freeze_travel_counts * encoder.resolution_m + noise,
            freeze_possible=v_freeze_max > 0.0,
            blind_gain_m_s_per_a=flow_assist / (ir * ap), budget_m=safety.blind_budget_m,
            stall_floor_s=envelope.host_stall_s, watchdog_s=safety.device_watchdog_s,
            move_gain_m_s_per_a=g_m / ap, move_drain_m_s=ctl_hi * p_m / ap,
            move_bias_a=set_null_bias_error_a(u, m.valve_null_bias_a), move_lag_s=lag,
            move_margin_m=noise + 2.0 * encoder.resolution_m,
            away_speed_m_s=ctl_hi * f_step / (ap * ap),
            load_error_m=ctl_hi * max(f_load, f_step) * safety.runaway_error_lag_s / (ap * ap),
            away_margin_m=2.0 * f_step * m.total_volume_m3 / (4.0 * beta_lo * ap * ap) + noise
            + 2.0 * encoder.resolution_m)

    # --- evaluated in the cycle (plain floats) ---------------------------------------------

    def jump_m(self, dt_s: float) -> float:
        """The largest step between two readings dt_s of device time apart."""
        return self.top_speed_m_s * dt_s + self.compliance_m + self.noise_m + self.count_m

    def blind_speed_m_s(self, u_a: float) -> float:
        """The fastest the held current u_a may move the piston (assisting load, the rig's null off by db)."""
        d = u_a - self.null_a
        d = (d if d >= 0.0 else -d) + self.bias_error_a
        return self.blind_gain_m_s_per_a * (d if d < self.rated_a else self.rated_a)

    def blind_limit_s(self, u_a: float) -> float:
        """How long the loop may stay blind with u_a held: the budget's time, at most the DSP's
        watchdog, and at least the envelope's host stall (ridden through whatever the current)."""
        v = self.blind_speed_m_s(u_a)
        t = self.budget_m / v if v > 0.0 else math.inf
        if t > self.watchdog_s:
            t = self.watchdog_s
        return t if t > self.stall_floor_s else self.stall_floor_s

    def freeze_speed_m_s(self, u_a: float) -> float:
        """The speed u_a guarantees at the worst corner under the envelope's load (<= 0: none)."""
        d = u_a - self.null_a
        d = d if d >= 0.0 else -d
        d = (d if d < self.rated_a else self.rated_a) - self.bias_error_a
        return self.freeze_gain_m_s_per_a * d - self.freeze_drain_m_s

    def move_speed_m_s(self, towards_a: float) -> float:
        """The slowest rig's speed with the current `towards_a` (A, beyond the null) pushing
        towards the reference (<= 0: no motion guaranteed)."""
        d = towards_a if towards_a < self.rated_a else self.rated_a
        return self.move_gain_m_s_per_a * (d - self.move_bias_a) - self.move_drain_m_s

    def rows(self, current_limit_a: float) -> dict[str, float]:
        """The figures of docs/safety.md's table (mm, mA, ms), for a report."""
        return {
            "jump_mm_per_period": self.jump_m(self.period_s) / MM,
            "top_speed_mm_s": self.top_speed_m_s / MM, "compliance_mm": self.compliance_m / MM,
            "noise_mm": self.noise_m / MM, "hold_current_ma": self.hold_current_a / MA,
            "freeze_speed_at_limit_mm_s": self.freeze_speed_m_s(self.null_a + current_limit_a) / MM,
            "blind_at_rest_ms": self.blind_limit_s(self.null_a) / MS,
            "blind_at_limit_ms": self.blind_limit_s(self.null_a + current_limit_a) / MS,
            "move_speed_at_limit_mm_s": self.move_speed_m_s(current_limit_a) / MM,
            "clock_slack_ms": self.clock_slack_s / MS,
            "load_error_mm": self.load_error_m / MM, "away_speed_mm_s": self.away_speed_m_s / MM, "away_margin_mm": self.away_margin_m / MM,
        }
