"""What the device does with the valve when it is not following the host (docs/protocol.md,
"Safe action"): the action and the parameters of its position hold, derived from the model.

hold law: e = x_target - x, i = i_null + clamp(k_p e + clamp(k_i integral(e), +-i_c), +-i_c),
with K_v = k_u / a2 the valve's velocity gain (piston speed per ampere, rtctl.controllers.model)
and the piston an integrator x' = K_v (i - i_null) - v_d (v_d: the drift a load or a null
error causes): the loop s^2 + K_v k_p s + K_v k_i is given a double pole at omega_hold,
k_p = 2 omega_hold / K_v, k_i = omega_hold^2 / K_v. A proportional hold alone leaves
e = v_d / (K_v k_p): 2.3 mm for the leakage under 3 kN at 7 rad/s; the integral removes
it, and a drift that starts with the hold peaks at about v_d / (e omega_hold). A flow gain g
of 0.6-1.4x gives s^2 + 2 g w s + g w^2: w_n = sqrt(g) w, zeta = sqrt(g) = 0.77-1.18 (a 2 %
overshoot at 0.6x, none at 1.4x). docs/protocol.md "Safe action".
"""

from __future__ import annotations

from dataclasses import dataclass

ZERO_CURRENT, HOLD, CENTER = 0, 1, 2
SAFE_ACTIONS = {"zero-current": ZERO_CURRENT, "hold": HOLD, "center": CENTER}
SAFE_ACTION_NAMES = {v: k for k, v in SAFE_ACTIONS.items()}

HOLD_BANDWIDTH_RAD_S = 10.0     # well below the hydraulic mode (~ sqrt(a2)) and the host loop's
HOLD_LIMIT_SHARE = 1.0          # of rated current: what a load of the envelope needs (docs/safety.md)
CENTER_RATE_M_S = 0.01          # the centre target's slew: 37.5 mm take 3.75 s


@dataclass(frozen=True, slots=True)
class SafeAction:
    """The device's safe action and its hold law (SI)."""

    action: int = ZERO_CURRENT
    gain_a_per_m: float = 0.0       # k_p
    integral_a_per_m_s: float = 0.0  # k_i
    limit_a: float = 0.0            # |i - i_null| <= limit_a
    center_rate_m_s: float = CENTER_RATE_M_S

    @property
    def name(self) -> str:
        return SAFE_ACTION_NAMES[self.action]

    @property
    def takeover_window_s(self) -> float:
        """1 / omega_hold = k_p / (2 k_i): a piston still this long held a load (inf without a hold)."""
        return self.gain_a_per_m / (2.0 * self.integral_a_per_m_s) if self.integral_a_per_m_s > 0.0 else float("inf")

    @classmethod
    def derive(cls, name: str, velocity_gain_m_s_per_a: float, rated_current_a: float, *,
               bandwidth_rad_s: float = HOLD_BANDWIDTH_RAD_S, limit_share: float = HOLD_LIMIT_SHARE,
               center_rate_m_s: float = CENTER_RATE_M_S) -> SafeAction:
        """The action `name` with k_p = 2 bandwidth / K_v, k_i = bandwidth^2 / K_v and the clamp
        limit_share x rated."""
        if name not in SAFE_ACTIONS:
            raise ValueError(f"unknown safe action {name!r}; choose from {', '.join(SAFE_ACTIONS)}")
        if not (velocity_gain_m_s_per_a > 0 and rated_current_a > 0 and bandwidth_rad_s > 0
                and 0 < limit_share <= 1 and center_rate_m_s > 0):
            raise ValueError("velocity gain, rated current, bandwidth, limit share and centre rate must be > 0")
        kv = velocity_gain_m_s_per_a
        return cls(SAFE_ACTIONS[name], 2.0 * bandwidth_rad_s / kv, bandwidth_rad_s ** 2 / kv,
                   limit_share * rated_current_a, center_rate_m_s)
