"""The servo drive's logic, once for every simulated device: the simulated servo
(`rtctl.hil.plant.servo`) runs it with its plant on device time (whole periods), and the
loopback driver and the virtual DSP (`rtctl.hil.dsp.runner`) step that servo. No I/O and no
clock of its own: the time is passed in.

State machine (docs/protocol.md, "Device states"): IDLE -> ENABLED on a command with
enable = 1; ENABLED -> IDLE on enable = 0; ENABLED -> SAFE_FAULT when the watchdog trips
(no valid *new* command for `watchdog_s`: a repeated sequence number is not a sign of a
live host), which latches FAULT_WATCHDOG; only enable = 0 leaves SAFE_FAULT (to IDLE,
clearing the latch). Outside ENABLED the device runs its safe action (`safe_output()`, each
period, docs/protocol.md "Safe action"): zero-current applies the safe current; hold keeps the
position its own reading had when it went safe with a PI law around i_null (the safe current,
the bias-compensated null), clamped to i_null +- limit (rtctl.core.safe_action); center moves that
target to mid-stroke at a slew; with the reading invalid it applies i_null. The hydraulic lock
output (`lock`) is asserted in every state but ENABLED. A current above the valve's rating is
clamped to it and flagged FAULT_OVERCURRENT until an in-range command.

Device-side fault injection (rtctl.hil.plant.faults; the link faults belong to whoever owns
the link): `inject()` takes the active mask each period and the feedback frame of the
sample is spoilt accordingly: stale re-sends the previous frame (its sequence number does
not advance), freeze holds the last reading sent, jump offsets the reading by JUMP_M
towards mid-stroke, nan sends an invalid reading (the most negative count, FAULT_SENSOR
set) as an encoder error is reported on the wire; clock-freeze holds the frames' device time
and clock-rewind steps it back a tick per frame (the sequence number and the reading go on).
`stalled` (dsp-stall): the device applies no command, its watchdog is frozen and it sends
nothing. Valve-stuck acts in the servo (rtctl.hil.plant.servo): the spool no longer follows.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from rtctl.hil.plant import faults as F
from rtctl.drivers.wire import protocol
from rtctl.drivers.wire.protocol import (FAULT_END_STOP, FAULT_OVERCURRENT, FAULT_SENSOR, FAULT_WATCHDOG,
                                    STATE_ENABLED, STATE_IDLE, STATE_SAFE_FAULT)
from rtctl.core.params import EncoderParams, HydraulicParams
from rtctl.core.safe_action import CENTER, ZERO_CURRENT, SafeAction

DEFAULT_WATCHDOG_S = 0.1
# The faults the core applies to its feedback frames.
DEVICE_FAULTS = F.STALE | F.FREEZE | F.JUMP | F.NAN | F.CLOCK_FREEZE | F.CLOCK_REWIND | F.VALVE_STUCK
_CLOCK_FAULTS = F.CLOCK_FREEZE | F.CLOCK_REWIND
# Binary noise of a clock that counts periods (n * T - m * T against the watchdog time);
# far below the resolution of any wall clock the virtual DSP runs on.
TIME_TOLERANCE_S = 1e-9

# The hold takes over the last current of a piston that moved less than this within its
# take-over window (1 / w_h, SafeAction.takeover_window_s): 10 mm/s at 10 rad/s, whose own
# settling the hold overshoots by v / (e w_h) < 0.4 mm. A faster piston was moving or running away.
TAKEOVER_BAND_M = 1e-3

# What feedback() made of a sample.
NO_FRAME, NEW_FRAME, REPEATED_FRAME = 0, 1, 2

_FB = protocol.FEEDBACK
_POS, _SEQ, _ECHO, _FAULTS, _TIME = (_FB.field(n) for n in ("position", "seq", "cmd_seq", "faults", "time"))
_HB = protocol.HEARTBEAT
_H_STATE, _H_LOCK, _H_FAULTS, _H_OK, _H_ERR, _H_TRIPS = (
    _HB.field(n) for n in ("state", "lock", "faults", "rx_ok", "rx_errors", "watchdog_trips"))
INVALID_COUNTS = _POS.raw_min   # the reading of an encoder in error

StateListener = Callable[[int, str, float], None]   # (new state, reason, time)


class DeviceCore:
    """State machine, watchdog, current clamp, feedback frame and device-side faults."""

    __slots__ = ("rated_current_a", "safe_current_a", "watchdog_s", "on_state", "_mid_counts",
                 "_jump_step", "state", "latched", "live_faults", "current_a", "rx_ok", "rx_errors",
                 "watchdog_trips", "repeats", "cmd_seq", "last_cmd_s", "_last_seq", "injected",
                 "stalled", "fb_seq", "frame_counts", "frame_seq", "frame_echo", "frame_faults",
                 "frame_time_s", "frame_valid", "_sent", "_frozen", "_jump", "safe_action", "_res_m",
                 "_target_m", "_integral_a", "_clock_s", "_enabled_a", "_anchor", "_still_s")

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, *, safe_current_a: float = 0.0,
                 watchdog_s: float = DEFAULT_WATCHDOG_S, on_state: StateListener | None = None,
                 safe_action: SafeAction | None = None) -> None:
        if not watchdog_s > 0.0:
            raise ValueError("watchdog_s must be > 0")
        self.safe_action = safe_action or SafeAction()
        self._res_m = encoder.resolution_m
        self.rated_current_a = plant.rated_current_a
        self.safe_current_a = safe_current_a
        self.watchdog_s = watchdog_s
        self.on_state = on_state
        self._mid_counts = 0.5 * plant.stroke_m / encoder.resolution_m
        self._jump_step = round(F.JUMP_M / encoder.resolution_m)
        self.reset()

    def reset(self) -> None:
        """Power-up: IDLE, nothing latched, no frame sent yet."""
        self.state = STATE_IDLE
        self.latched = 0
        self.live_faults = 0
        self.current_a = self.safe_current_a
        self.rx_ok = 0
        self.rx_errors = 0
        self.watchdog_trips = 0
        self.repeats = 0
        self.cmd_seq = 0
        self.last_cmd_s = -math.inf
        self._last_seq = -1
        self.injected = 0
        self.stalled = False
        self.fb_seq = 0
        self.frame_counts = 0
        self.frame_seq = 0
        self.frame_echo = 0
        self.frame_faults = 0
        self.frame_time_s = 0.0
        self.frame_valid = True
        self._sent = False
        self._frozen: int | None = None
        self._jump: int | None = None
        self._clock_s: float | None = None     # the spoilt device time (clock-freeze, clock-rewind)
        self._target_m: float | None = None    # the safe action's position target
        self._integral_a = 0.0                  # its integral term
        self._enabled_a = self.safe_current_a   # the last current applied while ENABLED
        self._anchor = None                      # stillness: a reading, and how long the piston
        self._still_s = 0.0                      # has stayed within TAKEOVER_BAND_M of it

    @property
    def lock(self) -> bool:
        """The hydraulic lock output: asserted whenever the valve is not following the host."""
        return self.state != STATE_ENABLED

    @property
    def faults(self) -> int:
        """Latched and live fault bits (as in the heartbeat)."""
        return self.latched | self.live_faults

    # -- commands and watchdog ------------------------------------------------------------
    def command(self, seq: int, enable: bool, current_a: float, now_s: float) -> None:
        """A valid COMMAND (sequence number, enable, current) arrives at time now_s."""
        if self.stalled:
            return
        if seq != self._last_seq:
            self._last_seq = seq
            self.last_cmd_s = now_s
        else:
            self.repeats += 1           # a repeated frame is not a sign of a live host
        self.cmd_seq = seq
        old = self.state
        if old == STATE_ENABLED:
            new = STATE_ENABLED if enable else STATE_IDLE
        elif old == STATE_IDLE:
            new = STATE_ENABLED if enable else STATE_IDLE
        else:                           # SAFE_FAULT: only enable = 0 leaves it, and clears the latch
            new = STATE_SAFE_FAULT if enable else STATE_IDLE
            if not enable:
                self.latched = 0
        if new == STATE_ENABLED:
            self._target_m = None       # the next safe state holds where it then is
            rated = self.rated_current_a
            if -rated <= current_a <= rated:
                if self.live_faults & FAULT_OVERCURRENT:
                    self.live_faults &= ~FAULT_OVERCURRENT
            else:
                self.live_faults |= FAULT_OVERCURRENT
                current_a = math.copysign(rated, current_a)
            self.current_a = current_a
            self._enabled_a = current_a
        else:
            self.live_faults &= ~FAULT_OVERCURRENT
            self.current_a = self.safe_current_a
        if new != old:
            self.state = new
            if self.on_state is not None:
                reason = "enable" if new == STATE_ENABLED else (
                    "fault_cleared_by_enable=0" if old == STATE_SAFE_FAULT else "disable")
                self.on_state(new, reason, now_s)

    def rx_error(self, n: int = 1) -> None:
        """n frames rejected (CRC or malformed)."""
        self.rx_errors += n

    def check_watchdog(self, now_s: float) -> bool:
        """Trip the watchdog if ENABLED and no new command came for watchdog_s; True if it did."""
        if self.state != STATE_ENABLED or self.stalled \
                or not now_s - self.last_cmd_s > self.watchdog_s + TIME_TOLERANCE_S:
            return False
        self.current_a = self.safe_current_a
        self.latched |= FAULT_WATCHDOG
        self.watchdog_trips += 1
        self.live_faults &= ~FAULT_OVERCURRENT
        self.state = STATE_SAFE_FAULT
        if self.on_state is not None:
            self.on_state(STATE_SAFE_FAULT, "watchdog", now_s)
        return True

    def safe_output(self, counts: int, period_s: float) -> None:
        """Outside ENABLED: the safe action's valve current for the coming period, from the
        device's own reading `counts` (as spoilt by an injected encoder fault). In ENABLED: how
        long the piston has been still (the hold takes over a still piston's current)."""
        if self.stalled:
            return
        if self.state == STATE_ENABLED:
            self._watch_still(counts, period_s)
            return
        sa = self.safe_action
        null = self.safe_current_a
        reading = self._reading(counts)
        if sa.action == ZERO_CURRENT or reading is None:
            self.current_a = null       # best effort without a reading: the bias-compensated null
            return
        x = reading * self._res_m
        target = self._target_m
        lim = sa.limit_a
        if target is None:
            target = x                  # the position held at the moment it went safe
            # bumpless from the current that held a still piston (a load); a moving one's drove a
            # move or a runaway, and the integral starts empty
            held = max(-lim, min(lim, self._enabled_a - null))
            self._integral_a = held if self._still_s >= sa.takeover_window_s else 0.0
        if sa.action == CENTER:
            step = sa.center_rate_m_s * period_s
            target += max(-step, min(step, self._mid_counts * self._res_m - target))
        self._target_m = target
        e = target - x
        integral = max(-lim, min(lim, self._integral_a + sa.integral_a_per_m_s * e * period_s))
        self._integral_a = integral     # clamped: no wind-up beyond what the output may use
        i = null + max(-lim, min(lim, sa.gain_a_per_m * e + integral))
        rated = self.rated_current_a
        self.current_a = max(-rated, min(rated, i))

    def _watch_still(self, counts: int, period_s: float) -> None:
        """Time the reading has stayed within TAKEOVER_BAND_M of an anchor (0 when invalid)."""
        reading = self._reading(counts)
        if reading is None:
            self._anchor, self._still_s = None, 0.0
            return
        anchor = self._anchor
        if anchor is None or abs(reading - anchor) * self._res_m > TAKEOVER_BAND_M:
            self._anchor, self._still_s = reading, 0.0
        else:
            self._still_s += period_s

    def _reading(self, counts: int) -> int | None:
        """The device's own encoder reading under the injected faults; None when invalid."""
        injected = self.injected
        if injected & F.NAN or counts == INVALID_COUNTS:
            return None
        if injected & F.FREEZE and self._frozen is not None:
            counts = self._frozen
        if injected & F.JUMP and self._jump is not None:
            counts += self._jump
        return counts

    def set_end_stop(self, at_end_stop: bool) -> None:
        if at_end_stop:
            self.live_faults |= FAULT_END_STOP
        else:
            self.live_faults &= ~FAULT_END_STOP

    # -- feedback -------------------------------------------------------------------------
    def inject(self, mask: int) -> None:
        """The faults active this period (a rtctl.hil.plant.faults mask; the device-side ones act)."""
        mask &= DEVICE_FAULTS
        if not mask & F.FREEZE:
            self._frozen = None
        if not mask & F.JUMP:
            self._jump = None
        if not mask & _CLOCK_FAULTS:
            self._clock_s = None
        self.injected = mask

    def feedback(self, counts: int, time_s: float) -> int:
        """The frame of the encoder sample `counts` taken at device time time_s, into the
        frame_* fields: NEW_FRAME, REPEATED_FRAME (stale: the previous frame again) or
        NO_FRAME (stalled)."""
        if self.stalled:
            return NO_FRAME
        injected = self.injected
        faults = self.latched | self.live_faults
        valid = True
        if injected:
            if injected & F.STALE and self._sent:
                return REPEATED_FRAME
            counts = self._spoil(injected, counts)
            if injected & _CLOCK_FAULTS:
                time_s = self._spoil_clock(injected, time_s)
            if injected & F.NAN:
                valid = False
                counts = INVALID_COUNTS
                faults |= FAULT_SENSOR
        self.frame_counts = counts
        self.frame_seq = self.fb_seq
        self.frame_echo = self.cmd_seq
        self.frame_faults = faults
        self.frame_time_s = time_s
        self.frame_valid = valid
        self.fb_seq = (self.fb_seq + 1) & _SEQ.mask
        self._sent = True
        return NEW_FRAME

    def _spoil(self, injected: int, counts: int) -> int:
        """Freeze and jump. The frozen reading and the jump's direction are taken with the
        first frame of the fault (the feedback rate may be below the device's loop rate)."""
        sampled = counts
        if injected & F.FREEZE:
            if self._frozen is None:    # the last reading sent, as a stuck encoder holds it
                self._frozen = self.frame_counts if self._sent and self.frame_valid else counts
            counts = self._frozen
        if injected & F.JUMP:
            if self._jump is None:      # towards mid-stroke, so the reading stays inside the stroke
                self._jump = -self._jump_step if sampled > self._mid_counts else self._jump_step
            counts += self._jump
        return counts

    def _spoil_clock(self, injected: int, time_s: float) -> float:
        """Clock-freeze: the time of the last frame sent, from then on; clock-rewind: one tick
        (the time field's 10 us) further back with each frame."""
        held = self._clock_s
        if held is None:
            held = self.frame_time_s if self._sent else time_s
        if injected & F.CLOCK_REWIND:
            held -= _TIME.scale
        self._clock_s = held
        return held

    def feedback_word(self) -> int:
        """The last frame as a FEEDBACK payload word (drivers/wire/protocol.py)."""
        t_raw = round(self.frame_time_s / _TIME.scale) & _TIME.mask
        return ((self.frame_counts & _POS.mask) << _POS.start | self.frame_seq << _SEQ.start
                | (self.frame_echo & _ECHO.mask) << _ECHO.start
                | (self.frame_faults & _FAULTS.mask) << _FAULTS.start | t_raw << _TIME.start)

    def heartbeat_word(self) -> int:
        """State and counters as a HEARTBEAT payload word."""
        return (self.state << _H_STATE.start | int(self.lock) << _H_LOCK.start
                | (self.faults & _H_FAULTS.mask) << _H_FAULTS.start
                | (self.rx_ok & _H_OK.mask) << _H_OK.start | (self.rx_errors & _H_ERR.mask) << _H_ERR.start
                | (self.watchdog_trips & _H_TRIPS.mask) << _H_TRIPS.start)
