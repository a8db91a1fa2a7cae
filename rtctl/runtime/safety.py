"""Safety: input checks on the feedback, runaway bounds on the controller, output limits on
the command (their config: the `safety:` section, rtctl/config/safety.py).

    driver.read() -> InputChecks.check() -> controller.update() -> RunawayMonitor.check()
      -> OutputLimits.apply() -> write

All three run once per control period: plain floats, no allocation, no formatting. A
check returns OK or a fault code (rtctl/core/fault.py, the one spelling); the cause text of a
code is built only when it is reported (`InputChecks.describe`). The runaway bounds are
rtctl/runtime/runaway.py; the supervisor (rtctl/runtime/supervisor.py) acts on a runaway: fallback
controller, or the fault latch. The limits come from the config's `safety:` section
(configs/testbed.yaml explains each value).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from rtctl.drivers.base import Feedback
from rtctl.drivers.wire.protocol import FAULT_END_STOP
from rtctl.core.fault import (DEVICE_FAULT, FROZEN, HEARTBEAT, JUMP, NON_FINITE, OK, OUT_OF_RANGE, OVERRUN,
                              STALE_AGE, STALE_SEQ, Cause)
from rtctl.core.params import HydraulicParams
from rtctl.config import DEVICE_BITS, Config, LimitsConfig, SafetyConfig

_NAN = math.nan
# The fixed part of the cause text of each code the checks here produce.
CAUSES: dict[str, str] = {
    OK: "no fault",
    STALE_AGE: "stale feedback: no new frame",
    STALE_SEQ: "stale feedback: repeated sequence number",
    NON_FINITE: "non-finite encoder position",
    OUT_OF_RANGE: "encoder position out of range",
    JUMP: "encoder jump beyond the rated flow",
    FROZEN: "encoder frozen while the command demands motion",
    DEVICE_FAULT: "DSP reports a fault",
    HEARTBEAT: "DSP heartbeat missing",
    OVERRUN: "overrun burst",
}

class InputChecks:
    """Plausibility of each feedback sample; `check` returns OK or the code of the first fault found.

    After a fault, `value` and `limit` hold the measured quantity and its bound (SI) for
    `describe`. `reset` forgets the history (on arming).
    """

    def __init__(self, cfg: SafetyConfig, period_s: float, model: HydraulicParams,
                 resolution_m: float, null_current_a: float = 0.0) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self._stale_s = cfg.stale_periods * period_s
        self._stale_n = cfg.stale_periods
        # Encoder jump: what the rated flow moves the piston per second, with margin (an
        # assisting load can push the flow up to sqrt(2) x rated), plus a few counts for
        # quantisation and noise.
        self._jump_rate = cfg.jump_margin * model.max_speed_m_s
        self._jump_extra = cfg.jump_extra_counts * resolution_m
        self._half_count = 0.5 * resolution_m   # readings are whole counts: half a count is motion
        self._lo = -cfg.position_margin_m
        self._hi = model.stroke_m + cfg.position_margin_m
        self._freeze_i = cfg.freeze_current_a
        self._null = null_current_a
        self._freeze_s = cfg.freeze_s
        self._hb_s = cfg.heartbeat_timeout_s
        self._dev_mask = cfg.device_fault_mask
        self._overrun_n = cfg.overrun_trip_periods
        self.value = 0.0
        self.limit = 0.0
        self.reset()

    def reset(self) -> None:
        self._last_y = math.nan
        self._last_dev_t = 0.0
        self._last_seq = -1
        self._repeats = 0
        self._freeze_t0 = math.nan
        self._freeze_y = math.nan
        self._missed = 0
        self.code = OK

    def _trip(self, code: str, value: float, limit: float) -> str:
        self.code = code
        self.value = value
        self.limit = limit
        return code

    def check(self, fb: Feedback, u_last_a: float, t_s: float, heartbeat_age_s: float = 0.0) -> str:
        """Checks on the sample read at loop time t_s, with u_last_a the current applied since the last one."""
        if fb.age_s > self._stale_s:
            return self._trip(STALE_AGE, fb.age_s, self._stale_s)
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
        seq = fb.seq
        if seq == self._last_seq:
            if fb.fresh:
                self._repeats += 1
                if self._repeats >= self._stale_n:
                    return self._trip(STALE_SEQ, float(self._repeats), float(self._stale_n))
            return OK       # no new sample: nothing else to judge
        self._repeats = 0
        self._last_seq = seq
        t_dev = fb.device_time_s
        last = self._last_y
        if last == last:    # not NaN: there is a previous sample
            # Travel is judged over the device time between the two samples (a host stall
            # delivers a sample several periods newer), at least one period, at most 1 s.
            dt = t_dev - self._last_dev_t
            if not dt >= self.period_s:
                dt = self.period_s
            elif dt > 1.0:
                dt = 1.0
            allowed = self._jump_rate * dt + self._jump_extra
            step = y - last if y >= last else last - y
            if step > allowed:
                return self._trip(JUMP, step, allowed)
        self._last_y = y
        self._last_dev_t = t_dev
        # Frozen encoder: a demanding command and not one count of motion for freeze_s.
        du = u_last_a - self._null
        if (du >= self._freeze_i or -du >= self._freeze_i) and not fb.device_faults & FAULT_END_STOP:
            if self._freeze_t0 != self._freeze_t0:
                self._freeze_t0 = t_s
                self._freeze_y = y
            elif y - self._freeze_y >= self._half_count or self._freeze_y - y >= self._half_count:
                self._freeze_t0 = t_s
                self._freeze_y = y
            elif t_s - self._freeze_t0 >= self._freeze_s - 1e-9:
                return self._trip(FROZEN, t_s - self._freeze_t0, self._freeze_s)
        else:
            self._freeze_t0 = _NAN
        return OK

    def timing(self, missed_periods: int) -> str:
        """Overrun burst: `missed_periods` skipped by this cycle; consecutive late cycles add up."""
        if missed_periods <= 0:
            self._missed = 0
            return OK
        self._missed += missed_periods
        if self._missed >= self._overrun_n:
            return self._trip(OVERRUN, float(self._missed), float(self._overrun_n))
        return OK

    def describe(self, code: str) -> str:
        """The one-line cause of a fault code (formats: call once, on the fault path)."""
        base = CAUSES.get(code, f"fault {code}")
        v, lim = self.value, self.limit
        if code == STALE_AGE:
            return f"{base} for {v * 1e3:.4g} ms (limit {lim * 1e3:.4g} ms)"
        if code == STALE_SEQ:
            return f"{base} {v:.0f} times (limit {lim:.0f})"
        if code == NON_FINITE:
            return f"{base} ({v})"
        if code == OUT_OF_RANGE:
            return f"{base}: {v * 1e3:.4g} mm (limit {lim * 1e3:.4g} mm)"
        if code == JUMP:
            return f"{base}: {v * 1e3:.4g} mm in one sample (limit {lim * 1e3:.3g} mm)"
        if code == FROZEN:
            return f"{base} for {v * 1e3:.4g} ms (limit {lim * 1e3:.4g} ms)"
        if code == DEVICE_FAULT:
            bits = int(v)
            names = [n for n, b in DEVICE_BITS.items() if bits & b]
            return f"{base}: {', '.join(names) or hex(bits)}"
        if code == HEARTBEAT:
            return f"{base} for {v * 1e3:.4g} ms (limit {lim * 1e3:.4g} ms)"
        if code == OVERRUN:
            return f"{base}: {v:.0f} periods missed (limit {lim:.0f})"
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
    `on_trip()` is called then too). With a device that sends heartbeats (the feedback's
    `heartbeat_rx_s` is not NaN) a missing heartbeat trips too; the time before the first one
    counts from the first check.
    """

    def __init__(self, config: Config, period_s: float, cfg: SafetyConfig | None = None,
                 on_trip: Callable[[], None] | None = None) -> None:
        cfg = cfg if cfg is not None else config.safety
        self.cfg = cfg
        self.inputs = InputChecks(cfg, period_s, config.model, config.encoder.resolution_m,
                                  config.limits.safe_current_a)
        self.limits = OutputLimits(cfg, config.limits, period_s)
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
        code = self.inputs.check(fb, u_last_a, t_s, hb_age)
        return None if code == OK else self._cause(code)

    def timing(self, missed_periods: int) -> Cause | None:
        code = self.inputs.timing(missed_periods)
        return None if code == OK else self._cause(code)
