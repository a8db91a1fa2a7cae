"""Safety: input checks on the feedback, runaway bounds on the controller, output limits on
the command (their config: the `safety:` section, rtctl/config/safety.py).

    driver.read() -> InputChecks.check() -> controller.update() -> RunawayMonitor.check()
      -> OutputLimits.apply() -> write

All three run once per control period: plain floats and ints, no allocation, no
formatting. A check returns 0 or a code; the cause text of a code is built only when it
is reported (`InputChecks.describe`, `RunawayMonitor.describe`). The supervisor
(rtctl/supervisor.py) acts on a runaway: fallback controller, or the fault latch. The
limits come from the config's `safety:` section (configs/testbed.yaml explains each value).
"""

from __future__ import annotations

import math
import time

from rtctl.drivers.base import Feedback
from rtctl.drivers.protocol import FAULT_END_STOP
from rtctl.params import HydraulicParams
from rtctl.config import DEVICE_BITS, Config, LimitsConfig, SafetyConfig

# Fault codes. 0 is "no fault"; the loop and the supervisor report the others.
OK = 0
STALE_AGE = 1       # no new feedback frame for more than stale_periods
STALE_SEQ = 2       # frames keep arriving with the same sequence number
NON_FINITE = 3      # position is NaN or infinite
OUT_OF_RANGE = 4    # position outside the stroke (plus margin): impossible
JUMP = 5            # position moved further than the rated flow allows
FROZEN = 6          # the command demands motion and the encoder does not move
DEVICE_FAULT = 7    # the DSP reports a fault bit
HEARTBEAT = 8       # no DSP heartbeat within heartbeat_timeout
OVERRUN = 9         # a burst of missed control periods
LINK = 10           # the driver raised (EIO, device gone, bus off)
CONTROLLER = 11     # the controller returned a non-finite current
STOPPED = 12        # the loop was asked to stop while active (SIGTERM, ctl stop)

# Short names (for tables, status and JSON) and the fixed part of each cause text.
FAULT_KEYS: tuple[str, ...] = ("ok", "stale", "stale-seq", "non-finite", "out-of-range", "jump",
                               "frozen", "device-fault", "heartbeat", "overrun", "link",
                               "controller", "stopped")
CAUSES: tuple[str, ...] = (
    "no fault",
    "stale feedback: no new frame",
    "stale feedback: repeated sequence number",
    "non-finite encoder position",
    "encoder position out of range",
    "encoder jump beyond the rated flow",
    "encoder frozen while the command demands motion",
    "DSP reports a fault",
    "DSP heartbeat missing",
    "overrun burst",
    "link failure",
    "controller returned a non-finite current",
    "stopped",
)

class InputChecks:
    """Plausibility of each feedback sample; `check` returns OK or the first fault code found.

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

    def _trip(self, code: int, value: float, limit: float) -> int:
        self.code = code
        self.value = value
        self.limit = limit
        return code

    def check(self, fb: Feedback, u_last_a: float, t_s: float, heartbeat_age_s: float = 0.0) -> int:
        """Checks on the sample read at loop time t_s, with u_last_a the current applied since the last one."""
        if fb.age_s > self._stale_s:
            return self._trip(STALE_AGE, fb.age_s, self._stale_s)
        if heartbeat_age_s > self._hb_s:
            return self._trip(HEARTBEAT, heartbeat_age_s, self._hb_s)
        faults = fb.device_faults & self._dev_mask
        if faults:
            return self._trip(DEVICE_FAULT, float(faults), float(self._dev_mask))
        y = fb.position_m
        if not math.isfinite(y):
            return self._trip(NON_FINITE, y, 0.0)
        if y < self._lo or y > self._hi:
            return self._trip(OUT_OF_RANGE, y, self._lo if y < self._lo else self._hi)
        if fb.seq == self._last_seq:
            if fb.fresh:
                self._repeats += 1
                if self._repeats >= self._stale_n:
                    return self._trip(STALE_SEQ, float(self._repeats), float(self._stale_n))
            return OK       # no new sample: nothing else to judge
        self._repeats = 0
        self._last_seq = fb.seq
        last = self._last_y
        if last == last:    # not NaN: there is a previous sample
            # Travel is judged over the device time between the two samples (a host stall
            # delivers a sample several periods newer), at least one period, at most 1 s.
            dt = fb.device_time_s - self._last_dev_t
            if not dt >= self.period_s:
                dt = self.period_s
            elif dt > 1.0:
                dt = 1.0
            allowed = self._jump_rate * dt + self._jump_extra
            step = y - last if y >= last else last - y
            if step > allowed:
                return self._trip(JUMP, step, allowed)
        self._last_y = y
        self._last_dev_t = fb.device_time_s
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
            self._freeze_t0 = math.nan
        return OK

    def timing(self, missed_periods: int) -> int:
        """Overrun burst: `missed_periods` skipped by this cycle; consecutive late cycles add up."""
        if missed_periods <= 0:
            self._missed = 0
            return OK
        self._missed += missed_periods
        if self._missed >= self._overrun_n:
            return self._trip(OVERRUN, float(self._missed), float(self._overrun_n))
        return OK

    def describe(self, code: int) -> str:
        """The one-line cause of a fault code (formats: call once, on the fault path)."""
        base = CAUSES[code] if 0 <= code < len(CAUSES) else f"fault {code}"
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
    * Innovation, for controllers that declare one (`Controller.innovation_m`, the SMCs'
      |y - x1^|): above runaway_innovation_m continuously for runaway_innovation_s. A
      diverging observer shows here well before the position error grows.

    `check` is called once per active cycle (one period apart); it returns OK (0) or the
    code of the first bound exceeded, with `value`, `limit` and `held_s` for `describe`.
    `restart` forgets the timers (a new controller gets a fresh hold time); `reset` also
    the lagged reference (on arming).
    """

    # Codes (`code`, returned by `check`); the input checks' fault codes are a separate set.
    OK = 0
    TRACKING = 1    # |r - y| beyond what the reference's motion explains, for runaway_error_s
    INNOVATION = 2  # the controller's observer has lost the measurement: |y - x1^| too large

    __slots__ = ("floor_m", "lag_factor", "error_s", "innov_m", "innov_s", "_k_lag", "_r_lag", "_t_err",
                 "_t_inn", "code", "value", "limit", "held_s")

    def __init__(self, cfg: SafetyConfig, period_s: float) -> None:
        self.floor_m = cfg.runaway_error_floor_m
        self.lag_factor = cfg.runaway_error_lag_factor
        self.error_s = cfg.runaway_error_s - 1e-9     # float slack: hold / period cycles exactly
        self.innov_m = cfg.runaway_innovation_m
        self.innov_s = cfg.runaway_innovation_s - 1e-9
        lag = cfg.runaway_error_lag_s
        self._k_lag = 1.0 - math.exp(-period_s / lag) if lag > 0.0 else 1.0
        self.value = self.limit = self.held_s = 0.0
        self.reset()

    def reset(self) -> None:
        self._r_lag = math.nan
        self.restart()

    def restart(self) -> None:
        self._t_err = math.nan
        self._t_inn = math.nan
        self.code = self.OK

    def _trip(self, code: int, value: float, limit: float, held_s: float) -> int:
        self.code = code
        self.value = value
        self.limit = limit
        self.held_s = held_s
        return code

    def check(self, r_m: float, y_m: float, innovation_m: float | None, t_s: float) -> int:
        """Judge one cycle: reference r_m, measured y_m, the controller's innovation (None: none)."""
        rl = self._r_lag
        if rl != rl:
            rl = r_m
        else:
            rl += (r_m - rl) * self._k_lag
        self._r_lag = rl
        lag = r_m - rl
        if lag < 0.0:
            lag = -lag
        allowed = self.floor_m + self.lag_factor * lag
        e = r_m - y_m
        if e < 0.0:
            e = -e
        if e > allowed:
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

    A hook returns None, or the fault's one-line cause (`<key>: <cause>`, formatted only
    then); `code` keeps the last fault code. With a driver that reports when the DSP's
    last heartbeat arrived (`heartbeat_rx_s`, time.monotonic), a missing heartbeat trips
    too; the time before the first one counts from the first check.
    """

    def __init__(self, config: Config, period_s: float, driver: object | None = None,
                 cfg: SafetyConfig | None = None) -> None:
        cfg = cfg if cfg is not None else config.safety
        self.cfg = cfg
        self.inputs = InputChecks(cfg, period_s, config.model, config.encoder.resolution_m,
                                  config.limits.safe_current_a)
        self.limits = OutputLimits(cfg, config.limits, period_s)
        self._hb_driver = driver if hasattr(type(driver), "heartbeat_rx_s") else None
        self._t_first = math.nan
        self.code = OK

    @property
    def key(self) -> str:
        """Short name of the last fault ("ok" when none)."""
        return FAULT_KEYS[self.code]

    def reset(self) -> None:
        self.inputs.reset()
        self._t_first = math.nan
        self.code = OK

    def _cause(self, code: int) -> str:
        self.code = code
        return f"{FAULT_KEYS[code]}: {self.inputs.describe(code)}"

    def __call__(self, fb: Feedback, t_s: float, u_last_a: float) -> str | None:
        hb_age = 0.0
        drv = self._hb_driver
        if drv is not None:
            now = time.monotonic()
            if self._t_first != self._t_first:
                self._t_first = now
            last = drv.heartbeat_rx_s
            hb_age = now - (last if last > self._t_first else self._t_first)
        code = self.inputs.check(fb, u_last_a, t_s, hb_age)
        return None if code == OK else self._cause(code)

    def timing(self, missed_periods: int) -> str | None:
        code = self.inputs.timing(missed_periods)
        return None if code == OK else self._cause(code)
