"""Runaway supervision of the active controller (the supervisor acts on a trip: fallback or fault).

Judged by the loop once per active cycle, after the controller's update (held cycles
included): plain floats, no allocation; the cause text is built only on a trip (`describe`).
The bounds come from the config's `safety:` section (rtctl.runtime.safety.SafetyConfig); the
valve-limited move from the derived bounds (rtctl.runtime.bounds.SafetyBounds).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rtctl.runtime.bounds import SafetyBounds
    from rtctl.runtime.safety import SafetyConfig

# Short names of the runaway codes (RunawayMonitor.OK / TRACKING / INNOVATION), for causes and telemetry.
RUNAWAY_KEYS: tuple[str, ...] = ("ok", "tracking-error", "innovation")


class RunawayMonitor:
    """Runaway supervision of the active controller: is it still following the reference?

    * Tracking error: |r - y| above runaway_error_floor + k |r - r_lag| continuously for
      runaway_error_s, where r_lag is the reference through a first-order lag of
      runaway_error_lag_s and k is runaway_error_lag_factor. |r - r_lag| is the error of a
      sluggish but sane first-order follower: v * lag on a ramp at speed v, D e^(-t/lag)
      after a raw step of D; k covers a follower slower than that (a PID on a plant with
      less valve gain, the phase of its integral). The floor covers what a standing load
      leaves (the PID's steady error).
    * A valve-limited move is not a runaway: while the current applied pushes towards the
      reference and the piston's progress towards it keeps up with what the slowest rig of
      the set makes of that current (`SafetyBounds.move_speed_m_s`, integrated over the move,
      less the spool lag and the noise), the tracking timer does not run; a saturated valve on
      a slow rig, and a sluggish fallback, are then the valve's limit. A reading that does not
      follow (a frozen encoder, a stuck valve) falls behind within a few ms and the timer runs.
    * Innovation, for controllers that declare one (`Controller.innovation_m`, the SMCs'
      |y - x1^|): above runaway_innovation_m continuously for runaway_innovation_s. A
      diverging observer shows here well before the position error grows.

    `check` is called once per active cycle (one period apart); it returns OK (0) or the
    code of the first bound exceeded, with `value`, `limit` and `held_s` for `describe`.
    `restart` forgets the timers (a new controller gets a fresh hold time); `reset` also
    the lagged reference (on arming).
    """

    # Codes (`code`, returned by `check`; the telemetry's runaway column): the detail of a RUNAWAY fault.
    OK = 0
    TRACKING = 1    # |r - y| beyond what the reference's motion explains, for runaway_error_s
    INNOVATION = 2  # the controller's observer has lost the measurement: |y - x1^| too large

    __slots__ = ("floor_m", "lag_factor", "error_s", "innov_m", "innov_s", "_k_lag", "_r_lag", "_t_err",
                 "_t_inn", "code", "value", "limit", "held_s", "bounds", "_mv_dir", "_mv_y0", "_mv_t",
                 "_mv_expect")

    def __init__(self, cfg: SafetyConfig, period_s: float, bounds: SafetyBounds | None = None) -> None:
        self.floor_m = cfg.runaway_error_floor_m
        self.lag_factor = cfg.runaway_error_lag_factor
        self.error_s = cfg.runaway_error_s - 1e-9     # float slack: hold / period cycles exactly
        self.innov_m = cfg.runaway_innovation_m
        self.innov_s = cfg.runaway_innovation_s - 1e-9
        lag = cfg.runaway_error_lag_s
        self._k_lag = 1.0 - math.exp(-period_s / lag) if lag > 0.0 else 1.0
        self.value = self.limit = self.held_s = 0.0
        self.bounds = bounds     # None: no valve-limited moves (every bound as configured)
        self.reset()

    def reset(self) -> None:
        self._r_lag = math.nan
        self.restart()

    def restart(self) -> None:
        self._t_err = math.nan
        self._t_inn = math.nan
        self._mv_dir = 0.0
        self._mv_y0 = self._mv_t = self._mv_expect = 0.0
        self.code = self.OK

    def _trip(self, code: int, value: float, limit: float, held_s: float) -> int:
        self.code = code
        self.value = value
        self.limit = limit
        self.held_s = held_s
        return code

    def _valve_limited(self, e_m: float, y_m: float, u_a: float, t_s: float) -> bool:
        """The move towards the reference is as fast as the valve allows (the class docstring)."""
        b = self.bounds
        if b is None or not u_a == u_a:
            return False
        d = 1.0 if e_m > 0.0 else -1.0
        v = b.move_speed_m_s(d * (u_a - b.null_a))
        if not v > 0.0:
            self._mv_dir = 0.0
            return False
        if d != self._mv_dir:   # a new move: progress counts from here
            self._mv_dir, self._mv_y0, self._mv_t, self._mv_expect = d, y_m, t_s, 0.0
            return True
        self._mv_expect += v * (t_s - self._mv_t)   # u_a has acted since the last cycle
        self._mv_t = t_s
        return d * (y_m - self._mv_y0) >= self._mv_expect - b.move_margin_m - v * b.move_lag_s

    def follow(self, r_m: float) -> float:
        """Advance the lagged reference by one cycle of reference r_m; |r - r_lag| (m)."""
        rl = self._r_lag
        if rl != rl:
            rl = r_m
        else:
            rl += (r_m - rl) * self._k_lag
        self._r_lag = rl
        lag = r_m - rl
        return lag if lag >= 0.0 else -lag

    def check(self, r_m: float, y_m: float, innovation_m: float | None, t_s: float,
              u_a: float = math.nan) -> int:
        """Judge one cycle: reference r_m, measured y_m, the controller's innovation (None: none),
        u_a the current applied since the last cycle (NaN: unknown, no valve-limited move)."""
        allowed = self.floor_m + self.lag_factor * self.follow(r_m)
        e_signed = r_m - y_m
        e = e_signed if e_signed >= 0.0 else -e_signed
        if self._valve_limited(e_signed, y_m, u_a, t_s):
            self._t_err = math.nan
        elif e > allowed:
            t0 = self._t_err
            if t0 != t0:
                self._t_err = t_s
            elif t_s - t0 >= self.error_s:
                return self._trip(self.TRACKING, e, allowed, t_s - t0)
        else:
            self._t_err = math.nan
        if innovation_m is not None:
            a = innovation_m if innovation_m >= 0.0 else -innovation_m
            if not a <= self.innov_m:   # NaN too: an observer gone non-finite has lost y
                t0 = self._t_inn
                if t0 != t0:
                    self._t_inn = t_s
                elif t_s - t0 >= self.innov_s:
                    return self._trip(self.INNOVATION, a, self.innov_m, t_s - t0)
            else:
                self._t_inn = math.nan
        return self.OK

    def describe(self, code: int) -> str:
        """The one-line cause of a runaway code (formats: call once, on the trip path)."""
        v, lim, held = self.value * 1e3, self.limit * 1e3, self.held_s * 1e3
        if code == self.TRACKING:
            return f"tracking error {v:.4g} mm above {lim:.4g} mm for {held:.4g} ms"
        if code == self.INNOVATION:
            return f"observer innovation |y - x1^| {v:.4g} mm above {lim:.4g} mm for {held:.4g} ms"
        return "no runaway"
