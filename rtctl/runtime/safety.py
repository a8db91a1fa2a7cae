"""Safety: input checks on the feedback, runaway bounds on the controller, output limits on
the command (their config: the `safety:` section, rtctl/config/safety.py).

    driver.read() -> InputChecks.check() -> controller.update() -> RunawayMonitor.check()
      -> OutputLimits.apply() -> write

All three run once per control period: plain floats, no allocation, no formatting. A
check returns OK or a fault code (rtctl/core/fault.py, the one spelling); the cause text of a
code is built only when it is reported (`InputChecks.describe`). The runaway bounds are
rtctl/runtime/runaway.py; the supervisor (rtctl/runtime/supervisor.py) acts on a runaway: fallback
controller, or the fault latch. The limits come from the config's `safety:` section
(configs/testbed.yaml explains each value); the input checks' thresholds are derived from the
model, the uncertainty set and the envelope (rtctl/runtime/bounds.py, docs/safety.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from rtctl.drivers.base import Feedback
from rtctl.runtime.clock import Clock
from rtctl.drivers.wire.protocol import FAULT_END_STOP
from rtctl.core.fault import (CLOCK, DEVICE_FAULT, FROZEN, HEARTBEAT, JUMP, NON_FINITE, OK, OUT_OF_RANGE,
                              OVERRUN, STALE_AGE, STALE_SEQ, Cause)
from rtctl.config import DEVICE_BITS, Config, LimitsConfig, SafetyConfig
from rtctl.runtime.bounds import SafetyBounds

_NAN = math.nan
_SLACK_S = 1e-9    # float slack: loop times are whole periods, k * period - j * period is not
# The fixed part of the cause text of each code the checks here produce.
CAUSES: dict[str, str] = {
    OK: "no fault",
    STALE_AGE: "stale feedback: no new frame",
    STALE_SEQ: "stale feedback: repeated sequence number",
    NON_FINITE: "non-finite encoder position",
    OUT_OF_RANGE: "encoder position out of range",
    JUMP: "encoder jump beyond what the valve and the oil allow",
    CLOCK: "device clock implausible",
    FROZEN: "encoder frozen while the command demands motion",
    DEVICE_FAULT: "DSP reports a fault",
    HEARTBEAT: "DSP heartbeat missing",
    OVERRUN: "overrun burst",
}

class InputChecks:
    """Plausibility of each feedback sample; `check` returns OK or the code of the first fault found.

    Every threshold is a physical bound of `bounds` (rtctl/runtime/bounds.py). After a fault,
    `value` and `limit` hold the measured quantity and its bound (SI) for `describe`. `reset`
    forgets the history (on arming).
    """

    def __init__(self, cfg: SafetyConfig, bounds: SafetyBounds, stroke_m: float) -> None:
        self.cfg = cfg
        self.bounds = bounds
        self.period_s = bounds.period_s
        self._half_count = 0.5 * bounds.count_m   # readings are whole counts: half a count is motion
        self._lo = -cfg.position_margin_m
        self._hi = stroke_m + cfg.position_margin_m
        self._hb_s = cfg.heartbeat_timeout_s
        self._dev_mask = cfg.device_fault_mask
        self._floor_s = bounds.stall_floor_s
        self._slack_s = bounds.clock_slack_s
        self._freeze_on = bounds.freeze_possible
        # a reading beyond a soft zone and the jump bound from both ends cannot be at an end stop
        reach = cfg.soft_stroke_min_m + bounds.jump_m(bounds.period_s)
        self._stop_lo, self._stop_hi = reach, cfg.soft_stroke_max_m - bounds.jump_m(bounds.period_s)
        self.value = 0.0
        self.limit = 0.0
        self.reset()

    def reset(self) -> None:
        self._last_y = math.nan
        self._last_dev_t = 0.0
        self._last_host_s = 0.0
        self._last_seq = -1
        self._t_new = math.nan      # loop time of the cycle that read the newest new sample
        self._fz_t0 = math.nan      # frozen check: start of the current demand, its reading,
        self._fz_y = math.nan       # its direction and the travel it has guaranteed since the lag
        self._fz_dir = 0.0
        self._fz_travel = 0.0
        self._blind_s = 0.0         # overrun: consecutive missed time and the drift it allowed
        self._drift_m = 0.0
        self._stop_disagrees = False
        self.code = OK

    def _trip(self, code: str, value: float, limit: float) -> str:
        self.code = code
        self.value = value
        self.limit = limit
        return code

    def check(self, fb: Feedback, u_last_a: float, t_s: float, heartbeat_age_s: float = 0.0,
              host_s: float | None = None) -> str:
        """Checks on the sample read at loop time t_s (host clock `host_s` at the read, default
        t_s), with u_last_a the current applied since the last one."""
        seq = fb.seq
        new = seq != self._last_seq
        if not new:
            # No new sample: the held current moves the piston blind (stale feedback).
            blind = t_s - self._t_new
            if not blind >= fb.age_s:     # NaN too: no sample yet
                blind = fb.age_s
            if blind > self._floor_s + _SLACK_S:
                limit = self.bounds.blind_limit_s(u_last_a)
                if blind > limit + _SLACK_S:
                    return self._trip(STALE_SEQ if fb.fresh else STALE_AGE, blind, limit)
        if heartbeat_age_s > self._hb_s:
            return self._trip(HEARTBEAT, heartbeat_age_s, self._hb_s)
        faults = fb.device_faults & self._dev_mask
        if faults:
            return self._trip(DEVICE_FAULT, float(faults), float(self._dev_mask))
        y = fb.position_m
        if not y - y == 0.0:    # NaN or infinite (math.isfinite without the call)
            return self._trip(NON_FINITE, y, 0.0)
        if y < self._lo or y > self._hi:
            return self._trip(OUT_OF_RANGE, y, self._lo if y < self._lo else self._hi)
        if not new:
            return OK       # no new sample: nothing else to judge
        self._last_seq = seq
        self._t_new = t_s
        t_dev = fb.device_time_s
        host = (t_s if host_s is None else host_s) - fb.age_s    # when the frame arrived
        dt = self.period_s
        last = self._last_y
        if last == last:    # not NaN: there is a previous sample
            code = self._motion(y, last, t_dev - self._last_dev_t, host - self._last_host_s)
            if code != OK:
                return code
            gap = t_dev - self._last_dev_t
            if gap > dt:
                dt = gap
        self._last_y = y
        self._last_dev_t = t_dev
        self._last_host_s = host
        end_stop = fb.device_faults & FAULT_END_STOP
        if end_stop and self._stop_lo < y < self._stop_hi:
            # the device's end-stop flag (its own switch or sensor) and the encoder disagree
            self._stop_disagrees = True
            return self._trip(FROZEN, y, self._stop_lo)
        if self._freeze_on:
            return self._frozen(y, u_last_a, t_s, dt, end_stop)
        return OK

    def _motion(self, y: float, last: float, gap_s: float, host_gap_s: float) -> str:
        """Device time against the host's clock, then the travel since the last sample."""
        if not gap_s > 0.0:
            return self._trip(CLOCK, gap_s, 0.0)        # a new frame, the device's time stood still
        explained = host_gap_s + self._slack_s
        if gap_s > explained:
            return self._trip(CLOCK, gap_s, explained)  # more time than passed on the host
        allowed = self.bounds.jump_m(gap_s if gap_s > self.period_s else self.period_s)
        step = y - last if y >= last else last - y
        if step > allowed:
            return self._trip(JUMP, step, allowed)
        return OK

    def _frozen(self, y: float, u_a: float, t_s: float, dt_s: float, end_stop: int) -> str:
        """Frozen encoder: the current has guaranteed motion (beyond any load or bias of the
        envelope) and the reading has not moved; at an end stop the piston cannot move."""
        b = self.bounds
        v = b.freeze_speed_m_s(u_a)
        if not v > 0.0 or end_stop:
            self._fz_t0 = _NAN
            return OK
        direction = 1.0 if u_a > b.null_a else -1.0
        moved = y - self._fz_y
        if (self._fz_t0 != self._fz_t0 or direction != self._fz_dir or moved >= self._half_count
                or -moved >= self._half_count):
            self._fz_t0, self._fz_y, self._fz_dir, self._fz_travel = t_s, y, direction, 0.0
            return OK
        if t_s - self._fz_t0 > b.freeze_lag_s:
            self._fz_travel += v * dt_s
            if self._fz_travel >= b.freeze_travel_m:
                return self._trip(FROZEN, t_s - self._fz_t0, self._fz_travel)
        return OK

    def timing(self, missed_periods: int, u_a: float) -> str:
        """Overrun: `missed_periods` skipped by this cycle with the current u_a held; consecutive
        late cycles add up. The drift the held current allows over them is judged by the budget."""
        if missed_periods <= 0:
            self._blind_s = 0.0
            self._drift_m = 0.0
            return OK
        b = self.bounds
        blind = missed_periods * self.period_s
        self._blind_s += blind
        self._drift_m += b.blind_speed_m_s(u_a) * blind
        if self._blind_s > self._floor_s + _SLACK_S and (self._drift_m > b.budget_m
                                                        or self._blind_s >= b.watchdog_s - _SLACK_S):
            return self._trip(OVERRUN, self._blind_s, self._drift_m)
        return OK

    def describe(self, code: str) -> str:
        """The one-line cause of a fault code (formats: call once, on the fault path)."""
        base = CAUSES.get(code, f"fault {code}")
        v, lim = self.value, self.limit
        v3, lim3 = v * 1e3, lim * 1e3    # in ms or mm, as the code's quantity is a time or a length
        if code in (STALE_AGE, STALE_SEQ):
            return f"{base} for {v3:.4g} ms (limit {lim3:.4g} ms with the current held)"
        if code == NON_FINITE:
            return f"{base} ({v})"
        if code == OUT_OF_RANGE:
            return f"{base}: {v3:.4g} mm (limit {lim3:.4g} mm)"
        if code == JUMP:
            return f"{base}: {v3:.4g} mm in one sample (limit {lim3:.3g} mm)"
        if code == CLOCK:
            if lim == 0.0:
                return f"{base}: device time advanced {v3:.4g} ms while the sequence number advanced"
            return f"{base}: device time advanced {v3:.4g} ms, the host's clock explains {lim3:.4g} ms"
        if code == FROZEN and self._stop_disagrees:
            return (f"encoder disagrees with the end stop: the device reports one while the reading is "
                    f"{v3:.4g} mm, more than {lim3:.3g} mm from either end (the reading does not follow the piston)")
        if code == FROZEN:
            return (f"{base}: still for {v3:.4g} ms while the current guaranteed {lim3:.3g} mm of travel "
                    f"(hold current {self.bounds.hold_current_a * 1e3:.3g} mA)")
        if code == DEVICE_FAULT:
            bits = int(v)
            names = [n for n, b in DEVICE_BITS.items() if bits & b]
            return f"{base}: {', '.join(names) or hex(bits)}"
        if code == HEARTBEAT:
            return f"{base} for {v3:.4g} ms (limit {lim3:.4g} ms)"
        if code == OVERRUN:
            return (f"{base}: {round(v / self.period_s)} periods missed, the held current's drift "
                    f"up to {lim3:.3g} mm (budget {self.bounds.budget_m * 1e3:.3g} mm)")
        return base


# Bits of OutputLimits.active: which limiter changed the command this cycle.
CLAMPED = 1 << 0
SLEWED = 1 << 1
SOFT_STROKE = 1 << 2


class OutputLimits:
    """Current clamp, slew limit and soft stroke limits on the controller's command.

    The soft stroke limits keep the piston off the end stops: in the zone below
    soft_stroke_min (above soft_stroke_max) no current that drives further towards the
    stop passes; current that drives back out of the zone does. `null_current_a` is the
    current that centres the spool (the config's safe current). Apply after checking that
    the command is finite.
    """

    def __init__(self, cfg: SafetyConfig, limits: LimitsConfig, period_s: float) -> None:
        self.limit_a = limits.current_limit_a
        self.null_a = limits.safe_current_a
        self.slew_step_a = cfg.current_slew_a_per_s * period_s
        self.lo_m = cfg.soft_stroke_min_m
        self.hi_m = cfg.soft_stroke_max_m
        self.active = 0
        self.soft_stroke_cycles = 0   # cycles in which the soft stroke rule changed the command

    def apply(self, u_cmd_a: float, y_m: float, u_last_a: float) -> float:
        """The current to send, given the command, the measured position and the last current sent."""
        active = 0
        lim = self.limit_a
        u = u_cmd_a
        if u > lim:
            u = lim
            active = CLAMPED
        elif u < -lim:
            u = -lim
            active = CLAMPED
        step = self.slew_step_a
        if u > u_last_a + step:
            u = u_last_a + step
            active |= SLEWED
        elif u < u_last_a - step:
            u = u_last_a - step
            active |= SLEWED
        null = self.null_a
        if (y_m >= self.hi_m and u > null) or (y_m <= self.lo_m and u < null):
            u = null
            active |= SOFT_STROKE
            self.soft_stroke_cycles += 1
        self.active = active
        return u


class SafetyMonitor:
    """The loop's safety hooks built from one config, in the loop's shapes:

        ControlLoop(..., checks=[monitor], output_limits=monitor.limits,
                    timing_check=monitor.timing)

    A hook returns None, or the fault's `Cause` (its code and detail, formatted only then;
    `on_trip()` is called then too). The thresholds are `bounds`, derived once from the config
    for this loop period. `clock` is the loop's: the host's time at each read, against which the
    device's time is checked (without it, the loop time of the cycle: exact for a simulated
    clock, late by the wake-up latency on a real one). With a device that sends heartbeats (the
    feedback's `heartbeat_rx_s` is not NaN) a missing heartbeat trips too; the time before the
    first one counts from the first check.
    """

    def __init__(self, config: Config, period_s: float, cfg: SafetyConfig | None = None,
                 on_trip: Callable[[], None] | None = None, clock: Clock | None = None) -> None:
        cfg = cfg if cfg is not None else config.safety
        self.cfg = cfg
        self.bounds = SafetyBounds.from_config(config, period_s, cfg)
        self.inputs = InputChecks(cfg, self.bounds, config.model.stroke_m)
        self.limits = OutputLimits(cfg, config.limits, period_s)
        self._host_now = clock.now if clock is not None else None
        self._t_first = math.nan
        self.on_trip = on_trip

    def reset(self) -> None:
        self.inputs.reset()
        self._t_first = math.nan

    def _cause(self, code: str) -> Cause:
        cause = Cause(code, self.inputs.describe(code))
        if self.on_trip is not None:
            self.on_trip()
        return cause

    def __call__(self, fb: Feedback, t_s: float, u_last_a: float) -> Cause | None:
        hb_age = 0.0
        last = fb.heartbeat_rx_s
        if last == last:    # not NaN: the device sends heartbeats
            now = time.monotonic()
            if self._t_first != self._t_first:
                self._t_first = now
            hb_age = now - (last if last > self._t_first else self._t_first)
        host_now = self._host_now
        code = self.inputs.check(fb, u_last_a, t_s, hb_age, host_now() if host_now is not None else None)
        return None if code == OK else self._cause(code)

    def timing(self, missed_periods: int, u_a: float) -> Cause | None:
        code = self.inputs.timing(missed_periods, u_a)
        return None if code == OK else self._cause(code)
