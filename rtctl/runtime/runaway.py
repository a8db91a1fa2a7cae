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
RUNAWAY_KEYS: tuple[str, ...] = ("ok", "tracking-error", "innovation", "departure")


class RunawayMonitor:
    """Runaway supervision of the active controller: is it still following the reference?

    * Tracking error: |r - y| above runaway_error_floor + k |r - r_lag| continuously for
      runaway_error_s, where r_lag is the reference through a first-order lag of
      runaway_error_lag_s and k is runaway_error_lag_factor. |r - r_lag| is the error of a
      sluggish but sane first-order follower: v * lag on a ramp at speed v, D e^(-t/lag)
      after a raw step of D; k covers a follower slower than that (a PID on a plant with
      less valve gain, the phase of its integral). The floor covers what a standing load
      leaves (the PID's steady error): `runaway_error_floor_mm` (friction, noise, a small load)
      plus what the envelope's load change leaks past a follower of that lag at the set's
      leakiest rig (`SafetyBounds.load_error_m`).
    * A valve-limited move is not a runaway: while the current applied pushes towards the
      reference and the piston's progress towards it keeps up with what the slowest rig of
      the set makes of that current (`SafetyBounds.move_speed_m_s`, integrated over the move,
      less the spool lag and the noise), the tracking timer does not run; a saturated valve on
      a slow rig, and a sluggish fallback, are then the valve's limit. A reading that does not
      follow (a frozen encoder, a stuck valve) falls behind within a few ms and the timer runs.
    * Departure: while the current applied pushes one way (beyond the null's error) and does
      not ease, the piston may run away from the reference only as far as a load step explains
      (`SafetyBounds.away_speed_m_s`, after the spool lag). Further, the current drives it away
      (a sign error: pushing away, not turning round as a sane law does when the error grows)
      or the valve does not obey it (stuck: pushing towards the reference while the piston
      runs off). Caught within the lag and a few mm, long before the tracking bound.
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
    DEPARTURE = 3   # the piston runs away from the reference, the current not turning it

    __slots__ = ("floor_m", "lag_factor", "error_s", "innov_m", "innov_s", "_k_lag", "_r_lag", "_t_err",
                 "_t_inn", "code", "value", "limit", "held_s", "bounds", "_mv_dir", "_mv_y0", "_mv_t",
                 "_mv_expect", "_aw_dir", "_aw_t0", "_aw_y0", "_aw_p0", "_aw_e0")

    def __init__(self, cfg: SafetyConfig, period_s: float, bounds: SafetyBounds | None = None) -> None:
        # what a load of the envelope deflects a follower with the bound's lag: the floor's second part
        self.floor_m = cfg.runaway_error_floor_m + (bounds.load_error_m if bounds is not None else 0.0)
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
        self._aw_dir = 0.0
        self._aw_t0 = self._aw_y0 = self._aw_p0 = self._aw_e0 = 0.0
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

    def _departing(self, e_m: float, y_m: float, u_a: float, t_s: float) -> bool:
        """The piston runs away from the reference faster than a load explains (the class docstring)."""
        b = self.bounds
        a = e_m if e_m >= 0.0 else -e_m
        if b is None or not u_a == u_a or a <= b.move_margin_m:
            self._aw_dir = 0.0
            return False
        d = 1.0 if e_m > 0.0 else -1.0
        push = d * (u_a - b.null_a)      # > 0: towards the reference
        db = b.bias_error_a
        if -db < push < db:
            self._aw_dir = 0.0
            return False
        side = d if push > 0.0 else -d   # the episode's direction and the push's sign, in one
        p0 = self._aw_p0
        if side != self._aw_dir or (push - p0 < -db if push > 0.0 else push - p0 > db):
            # new, or the current eased (a sane law turning round): judge from here
            self._aw_dir, self._aw_t0, self._aw_y0, self._aw_p0, self._aw_e0 = side, t_s, y_m, push, a
            return False
        held = t_s - self._aw_t0
        if held < b.move_lag_s:
            return False
        # the piston's own motion away from the reference, and the error's growth: both, so
        # that a reference moving the same way (a follower just ahead of it) is no departure
        away = d * (self._aw_y0 - y_m)
        grown = a - self._aw_e0
        if grown < away:
            away = grown
        allowed = b.away_speed_m_s * held + b.away_margin_m
        if away > allowed:
            self._trip(self.DEPARTURE, away, allowed, held)
            return True
        return False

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
        if self._departing(e_signed, y_m, u_a, t_s):
            return self.DEPARTURE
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
        if code == self.DEPARTURE:
            return (f"the piston ran {v:.4g} mm away from the reference in {held:.4g} ms with the current "
                    f"not turning it; a load step explains {lim:.4g} mm")
        if code == self.INNOVATION:
            return f"observer innovation |y - x1^| {v:.4g} mm above {lim:.4g} mm for {held:.4g} ms"
        return "no runaway"
