"""The fixed-rate control loop: one code path for the daemon, HIL in real time and faster than real time.

One cycle is the phases `_read_and_check`, `_commit_requests`, `_update_with_fallback`, the
limit (`output_limits.apply` or `_clamp`), `_write`, `_record` and `_wait`: what each does is
docs/architecture.md's "One control cycle". The supervisor owns every state change; the loop
reports what it saw and reads the result back. Deadlines are absolute; a late cycle counts the
periods it missed as overruns and skips them (no catch-up burst). The controller is stepped by
the device time between the samples it is given, not at all on a repeated sample. Wake-up
latency and compute time go into histograms. The cycle allocates nothing except on the fault
path; what it needs is bound once per run.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from rtctl.drivers.base import Driver, DriverError
from rtctl.runtime.clock import Clock, TimingHistogram
from rtctl.config import LimitsConfig
from rtctl.controllers.base import Controller
from rtctl.reference import Reference, RefSample
from rtctl.core.fault import CONTROLLER, LINK, RUNAWAY, Cause, Fault
from rtctl.runtime.hooks import DEFAULT_CHECKS, Check, TimingCheck
from rtctl.runtime.runaway import RUNAWAY_KEYS
from rtctl.runtime.supervisor import (ARMED, FAULT, RESET_CHECKS, RUNNING, SEED, STOPPING, Supervisor,
                                      describe_failure)
from rtctl.telemetry.records import ArrayRecorder

if TYPE_CHECKING:
    from rtctl.runtime.safety import OutputLimits
    from rtctl.telemetry.writer import TelemetryRing

_FOREVER = sys.maxsize
# A gap between feedback samples longer than this is not integrated over (the stale-feedback
# check owns that case); the controller then steps one period.
_MAX_GAP_PERIODS = 50
_NO_TERMS: tuple[float, ...] = ()
_isfinite = math.isfinite


class LoopResult:
    """What a run did: counts, and the newest fault the supervisor latched (None when none)."""

    __slots__ = ("cycles", "overruns", "_supervisor")

    def __init__(self, supervisor: Supervisor) -> None:
        self.cycles = 0
        self.overruns = 0
        self._supervisor = supervisor

    @property
    def fault(self) -> Fault | None:
        """The supervisor's newest fault record (kept after a reset), None when none."""
        return self._supervisor.last_fault


class ControlLoop:
    """Runs the supervisor's controller on `driver` at a fixed period on `clock`.

    Without a supervisor the loop arms at start, ends at a fault and has no fallback (a HIL
    run). The safety hooks (rtctl/runtime/hooks.py): `checks` right after the read,
    `output_limits.apply` in place of the clamp, `timing_check` on each cycle's missed
    periods; a hook's Cause latches a fault, and a check with `reset()` is reset with it.
    `recorder` takes the HIL columns of the initial controller, `sink` every cycle and the
    final safe command (the daemon's telemetry ring).
    """

    def __init__(self, driver: Driver, controller: Controller, reference: Reference, clock: Clock,
                 *, period_s: float, limits: LimitsConfig, recorder: ArrayRecorder | None = None,
                 supervisor: Supervisor | None = None,
                 checks: Sequence[Check] | None = None, output_limits: OutputLimits | None = None,
                 timing_check: TimingCheck | None = None, sink: TelemetryRing | None = None) -> None:
        if not period_s > 0.0:
            raise ValueError("period_s must be > 0")
        self.driver = driver
        self.clock = clock
        self.period_s = period_s
        self.limits = limits
        self.recorder = recorder
        self.supervisor = supervisor if supervisor is not None else Supervisor(stop_on_fault=True)
        self.supervisor.attach(controller, reference)
        self.checks: tuple[Check, ...] = tuple(checks) if checks is not None else DEFAULT_CHECKS
        self.output_limits = output_limits
        self.timing_check = timing_check
        self.sink = sink
        self.ref = RefSample()
        self.result = LoopResult(self.supervisor)
        self.u_a = limits.safe_current_a   # the last current written to the driver
        self.u_out_a = limits.safe_current_a
        self.y_m = math.nan
        self.latency = TimingHistogram()   # wake-up latency: woken minus deadline
        self.compute = TimingHistogram()   # woken to command written
        self.overshoot = TimingHistogram()  # how late the OS ended the clock's sleep (before its spin)
        self.running = False
        self.t0_s = math.nan               # clock time of cycle 0's deadline
        self.sleep_deadline_s = 0.0        # deadline being slept towards; 0 while computing
        self._recorded_controller = controller
        self._nan_terms = (math.nan,) * len(controller.term_names)
        self._begin_run_state()

    def _begin_run_state(self) -> None:   # what one run keeps from cycle to cycle
        self._slot = 0                     # scheduled slot; skipped slots advance it without a cycle
        self._dt_s = self.period_s         # device time since the previous sample (the update's step)
        self._max_gap_s = _MAX_GAP_PERIODS * self.period_s
        self._t_device_s = math.nan        # device time of the previous feedback
        self._new_sample = True
        self._held_controller: Controller | None = None   # the controller whose output is held
        self._held_command_a = math.nan
        self._x_true_m = math.nan           # a simulated device's truth at the last sample read
        self._force_n = math.nan
        self._measure_overshoot = self.clock.realtime   # a wall clock's sleep ends late by its overshoot
        self.t_s = 0.0

    @property
    def controller(self) -> Controller:
        """The active controller (the supervisor's)."""
        return self.supervisor.controller

    @property
    def reference(self) -> Reference:
        """The reference being tracked (the supervisor's)."""
        return self.supervisor.reference

    def reset_checks(self) -> None:
        """Forget the checks' history (when the supervisor has cleared a fault)."""
        for check in self.checks:
            reset = getattr(check, "reset", None)
            if reset is not None:
                reset()

    def run(self, duration_s: float) -> LoopResult:
        """Run for `duration_s` of loop time (round(duration / period) periods; inf: until stopped)."""
        n_slots = _FOREVER if math.isinf(duration_s) else int(round(duration_s / self.period_s))
        self.supervisor.request_arm()
        self._begin_run_state()
        self.running = True
        try:
            t = self._cycles(n_slots)
        except BaseException:
            self._finish(self.t_s)  # valve safe even when an error escapes the cycle
            raise
        finally:
            self.running = False
            self.sleep_deadline_s = 0.0
        self._finish(t)
        return self.result

    def _cycles(self, n_slots: int) -> float:
        """The cycles, phase by phase, until `n_slots` slots have passed or the supervisor ends
        the run; the loop time the final safe command is recorded at."""
        period = self.period_s
        sup = self.supervisor
        ref = self.ref
        result = self.result
        safe_a = self.limits.safe_current_a
        nan = math.nan
        record_latency = self.latency.add
        record_compute = self.compute.add
        now = self.clock.now
        feedback_judged = sup.feedback_judged
        read_and_check, update_with_fallback = self._read_and_check, self._update_with_fallback
        limit = self.output_limits.apply if self.output_limits is not None else self._clamp
        write, record, wait = self._write, self._record, self._wait
        t0 = wake = self.t0_s = now()
        reference = sup.reference    # changed only by a commit
        cycle = 0
        while self._slot < n_slots:
            t = self.t_s = self._slot * period
            latency = wake - (t0 + t)
            record_latency(latency)
            cause = read_and_check(t)
            y = self.y_m
            reference.sample(t, ref)
            feedback_judged(cycle, t, cause, y)
            if cause is not None and sup.ends_run:
                return t
            answered = sup.pending
            if answered:
                if self._commit_requests(cycle, t, y):
                    return t
                reference = sup.reference
            state = sup.state
            if state == ARMED or state == RUNNING:
                u_cmd = update_with_fallback(cycle, t, y)
                state = sup.state
                active = state != FAULT      # else the update latched a fault (no fallback)
                if not active and sup.stop_on_fault:
                    return t
            else:
                u_cmd = nan
                active = False
            u = limit(u_cmd, y, self.u_a) if active else safe_a
            if not write(cycle, t, u, active, state):
                return t
            compute = now() - wake
            record_compute(compute)
            record(t, y, u_cmd, u, state, active, latency, compute)
            if answered:
                sup.deliver()   # the requesters wake with the command out, the loop about to sleep
            cycle += 1
            result.cycles = cycle
            wake = wait(cycle - 1, t)
            if wake is None:
                return t
        return self._slot * period

    # --- the phases of one cycle -------------------------------------------------------------

    def _read_and_check(self, t_s: float) -> Cause | None:
        """Read the feedback (into `y_m`), find the device time since the last sample, and run
        the checks: None when the feedback is acceptable, else the first cause found."""
        try:
            fb = self.driver.read()
            y = fb.position_m
            # The controller integrates over the device time between the samples it is given
            # (more than a period after an overrun or a late frame); without a new sample it
            # is not stepped at all, or its observers would run ahead.
            t_device = fb.device_time_s
            gap = t_device - self._t_device_s
            self._new_sample = gap != 0.0
            self._dt_s = gap if 0.0 < gap <= self._max_gap_s else self.period_s
            self._t_device_s = t_device
            self.y_m = y
            self._x_true_m = fb.true_position_m
            self._force_n = fb.force_n
            # --- feedback checks: the one place where feedback is judged ---
            u_last = self.u_a
            for check in self.checks:
                cause = check(fb, t_s, u_last)
                if cause is not None:
                    return cause
            return None
        except DriverError as exc:
            self.y_m = math.nan
            fb = self.driver.feedback    # a simulated world goes on without the link: its truth
            self._x_true_m = fb.true_position_m
            self._force_n = fb.force_n
            return Cause(LINK, str(exc))

    def _commit_requests(self, cycle: int, t_s: float, y_m: float) -> bool:
        """Let the supervisor apply the posted requests (stop, reset, reference, switch, arm),
        then do what it asks of the loop: forget the checks' history, seed the active controller
        (bumpless: from the measurement, the reference and the current now applied). True when
        the loop is to stop."""
        sup = self.supervisor
        flags = sup.commit(cycle, t_s, y_m, self.ref)
        if flags & RESET_CHECKS:
            self.reset_checks()
        if flags & SEED:
            sup.controller.reset(self.ref, y_m, self.u_a)
        return sup.state == STOPPING

    def _update_with_fallback(self, cycle: int, t_s: float, y_m: float) -> float:
        """The active controller's command while armed or running; the fallback's when it fails
        or runs away (the supervisor decides; NaN when it latched a fault instead); the held
        command on a repeated sample, judged by the runaway bounds all the same."""
        sup = self.supervisor
        ctl = sup.controller
        cause, code = None, 0
        if not self._new_sample and ctl is self._held_controller:
            u_cmd = self._held_command_a   # no new sample: the command computed on the last one stands
        else:
            try:
                u_cmd = ctl.update(self.ref, y_m, self.u_a, self._dt_s)
                failure = None if _isfinite(u_cmd) else u_cmd
            except Exception as exc:  # noqa: BLE001 - any controller failure goes to the fallback
                failure = exc
            if failure is not None:
                cause = Cause(CONTROLLER, f"{ctl.name} {describe_failure(failure)}")
        # --- runaway supervision, held cycles too: is the active controller still following? ---
        runaway = sup.runaway
        if runaway is not None and sup.state != FAULT:
            if cause is not None:
                runaway.follow(self.ref.x_m)   # a failed controller is not judged; the lagged reference goes on
            elif runaway.check(self.ref.x_m, y_m, ctl.innovation_m(), t_s, self.u_a):
                code = runaway.code
                cause = Cause(RUNAWAY, f"{RUNAWAY_KEYS[code]} of {ctl.name}: {runaway.describe(code)}")
        if cause is not None:
            u_cmd = self._hand_over(cycle, t_s, y_m, cause, code)
            ctl = sup.controller
        self._held_command_a = u_cmd
        self._held_controller = ctl
        return u_cmd

    def _hand_over(self, cycle: int, t_s: float, y_m: float, cause: Cause, runaway_code: int = 0) -> float:
        """The one hand-over path: the active controller failed (`cause`); the supervisor names
        the fallback, the loop runs it, and its first command is returned; without a fallback,
        or when it fails at once, the fault latches and NaN is returned.

        After a failure the fallback is seeded bumplessly from the current now applied; after
        a runaway it starts afresh (`Controller.restart`) on the safe current: the current now
        applied is the runaway's, and a PID seeded with it (its integrator holding a saturated
        command) would carry the runaway on for seconds. The output limits' slew limit ramps
        the valve from the runaway's current to the fallback's."""
        sup = self.supervisor
        fallback = sup.fallback_for(cause, cycle, t_s)
        if fallback is not None and _isfinite(y_m):
            try:
                if runaway_code:
                    fallback.restart(self.ref, y_m, self.limits.safe_current_a)
                else:
                    fallback.reset(self.ref, y_m, self.u_a)
                u = fallback.update(self.ref, y_m, self.u_a, self.period_s)
            except Exception:  # noqa: BLE001 - a broken fallback is a fault, below
                u = math.nan
            if _isfinite(u):
                sup.handed_over(fallback, cause, cycle, t_s, runaway_code)
                return u
        sup.latch(sup.unrecovered(cause), cycle, t_s)
        return math.nan

    def _clamp(self, u_cmd_a: float, y_m: float, u_last_a: float) -> float:
        """The limit phase of a loop without output limits: the command within +-current_limit_a."""
        limit = self.limits.current_limit_a
        return limit if u_cmd_a > limit else (-limit if u_cmd_a < -limit else u_cmd_a)

    def _write(self, cycle: int, t_s: float, u_a: float, enable: bool, state: int) -> bool:
        """Send the current (enabled while armed or running); a link failure latches a fault.
        False when the loop is to stop."""
        self.u_out_a = u_a   # commanded this cycle, whether or not the write gets through
        try:
            self.driver.write(u_a, enable)
        except DriverError as exc:
            sup = self.supervisor
            if sup.state != FAULT:
                sup.latch(Cause(LINK, str(exc)), cycle, t_s)
                return not sup.ends_run
            return True
        self.u_a = u_a
        if state == ARMED:
            self.supervisor.command_sent()
        return True

    def _record(self, t_s: float, y_m: float, u_cmd_a: float, u_a: float, state: int, active: bool,
                latency_s: float, compute_s: float) -> None:
        """The cycle to the recorder (HIL columns) and the sink (the daemon's telemetry)."""
        sup = self.supervisor
        ctl = sup.controller
        terms = ctl.terms() if active else _NO_TERMS
        x_true, force = self._x_true_m, self._force_n
        recorder = self.recorder
        if recorder is not None:
            recorder.record(t_s, self.ref, y_m, x_true, force, u_cmd_a, u_a,
                            terms if ctl is self._recorded_controller and terms else self._nan_terms)
        sink = self.sink
        if sink is not None:
            sink.record(t_s, self.ref, y_m, x_true, force, u_cmd_a, u_a, sup.controller_id, state,
                        self.result.overruns, latency_s, compute_s, terms, sup.runaway_code,
                        self._t_device_s)

    def _wait(self, cycle: int, t_s: float) -> float | None:
        """Count the periods cycle `cycle` overran (skipped, not caught up), run the timing
        check, sleep to the next deadline; the wake-up time, None when the loop is to stop."""
        period = self.period_s
        t0 = self.t0_s
        clock = self.clock
        slot = self._slot + 1
        end = clock.now()
        late = end - (t0 + slot * period)
        missed = 0
        if late > 0.0:
            missed = int(late // period) + 1
            self.result.overruns += missed
            slot += missed
        self._slot = slot
        timing_check = self.timing_check
        if timing_check is not None:
            cause = timing_check(missed, self.u_a)
            if cause is not None and self.supervisor.state != FAULT:
                sup = self.supervisor
                sup.latch(cause, cycle, t_s)  # the next cycle sends the safe current
                if sup.ends_run:
                    return None
        deadline = t0 + slot * period
        self.sleep_deadline_s = deadline
        wake = clock.sleep_until(deadline)
        self.sleep_deadline_s = 0.0
        if wake is None:  # a Clock that does not report its wake-up time
            wake = clock.now()
        if self._measure_overshoot:
            self.overshoot.add(clock.sleep_overshoot_s)
        return wake

    def _finish(self, t_s: float) -> None:
        """Valve to the safe current, disabled, and that command recorded. Never raises."""
        sup = self.supervisor
        sup.finish()
        self.u_a = self.u_out_a = self.limits.safe_current_a
        try:
            self.driver.write(self.u_a, False)
        except DriverError:
            pass
        if self.sink is not None:
            self.sink.record(t_s, self.ref, self.y_m, self._x_true_m, self._force_n, math.nan, self.u_a,
                             sup.controller_id, sup.state, self.result.overruns, math.nan, math.nan,
                             _NO_TERMS, sup.runaway_code)
