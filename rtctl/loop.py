"""The fixed-rate control loop: one code path for the daemon, HIL in real time and faster than real time.

    driver.read() -> checks -> reference -> supervisor commit (stop / reset / reference / switch / arm)
      -> controller.update() (fallback on failure) -> runaway check (fallback on a trip)
      -> limits -> driver.write() -> record -> sleep

Only the driver, the clock and the supervisor's policy differ between modes. Deadlines
are absolute; a cycle that finishes late counts the periods it missed as overruns and
skips them (no catch-up burst). The controller is stepped by the device time between
the samples it is given, and not at all on a repeated sample. Each cycle's wake-up latency (woken minus deadline) and
compute time (woken to command written) go into histograms; the clock's `sleep_until`
reports the wake-up instant, so the loop reads the clock once more per cycle, after
the write, and once after the record for the overrun check. The cycle allocates no
lists, dicts or strings except on the fault path.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from rtctl.drivers.base import Driver, DriverError, Feedback
from rtctl.clock import Clock, TimingHistogram
from rtctl.config import LimitsConfig
from rtctl.controllers.base import Controller
from rtctl.reference import Reference, RefSample
from rtctl.supervisor import ARMED, FAULT, RUNNING, STOPPING, Supervisor, controller_id
from rtctl.telemetry import ArrayRecorder

Truth = Callable[[], tuple[float, float]]
# A feedback check, called with (feedback, loop time t_s, current applied since the last read):
# None when the feedback is acceptable, else the fault's one-line cause.
Check = Callable[[Feedback, float, float], "str | None"]
# A timing check, called every cycle with the periods that cycle missed (0 when on time).
TimingCheck = Callable[[int], "str | None"]

_FOREVER = sys.maxsize
# A gap between feedback samples longer than this is not integrated over (the stale-feedback
# check owns that case); the controller then steps one period.
_MAX_GAP_PERIODS = 50
_NO_TERMS: tuple[float, ...] = ()


def finite_position(fb: Feedback, t_s: float, u_last_a: float) -> str | None:
    """The encoder position must be a finite number."""
    y = fb.position_m
    if y - y == 0.0:
        return None
    return f"feedback: no valid encoder position ({y})"


DEFAULT_CHECKS: tuple[Check, ...] = (finite_position,)


class OutputLimits(Protocol):
    """Shapes the controller's command into the current sent (rtctl.safety.OutputLimits fits)."""

    def apply(self, u_cmd_a: float, y_m: float, u_last_a: float) -> float: ...


class Sink(Protocol):
    """A per-cycle telemetry consumer that must not block (rtctl.telemetry_writer.TelemetryRing)."""

    def record(self, t_s: float, ref: RefSample, y_m: float, x_true_m: float, force_n: float,
               u_cmd_a: float, u_a: float, ctl_id: int, state: int, overruns: int,
               latency_s: float, compute_s: float, terms: Sequence[float], runaway: int = 0) -> None: ...


@dataclass(slots=True)
class LoopResult:
    """What a run did: counts, and the fault that stopped it (None when it ran to the end)."""

    cycles: int = 0
    overruns: int = 0
    fault: str | None = None
    fault_cycle: int = -1


class ControlLoop:
    """Runs `controller` on `driver` at a fixed period on `clock`, under `supervisor`.

    Without a supervisor the loop arms at start, ends at a fault and has no fallback
    (a HIL run). The safety hooks, each in one place of the cycle:
    `checks` run in order right after the read (default: the position is finite);
    `output_limits.apply` replaces the plain clamp to +-current_limit_a;
    `timing_check` sees the periods each cycle missed. A hook returning a cause latches
    a fault; a check object with a `reset()` method is reset when the fault is reset.
    `recorder` takes the HIL columns of the initial controller; `sink` takes every
    cycle plus the final safe command (the daemon's telemetry ring).
    """

    def __init__(self, driver: Driver, controller: Controller, reference: Reference, clock: Clock,
                 *, period_s: float, limits: LimitsConfig, recorder: ArrayRecorder | None = None,
                 truth: Truth | None = None, supervisor: Supervisor | None = None,
                 checks: Sequence[Check] | None = None, output_limits: OutputLimits | None = None,
                 timing_check: TimingCheck | None = None, sink: Sink | None = None) -> None:
        if not period_s > 0.0:
            raise ValueError("period_s must be > 0")
        self.driver = driver
        self.controller = controller
        self.ctl_id = controller_id(controller.name)
        self.reference = reference
        self.clock = clock
        self.period_s = period_s
        self.limits = limits
        self.recorder = recorder
        self.truth = truth
        self.supervisor = supervisor if supervisor is not None else Supervisor(stop_on_fault=True)
        self.checks: tuple[Check, ...] = tuple(checks) if checks is not None else DEFAULT_CHECKS
        self.output_limits = output_limits
        self.timing_check = timing_check
        self.sink = sink
        self.ref = RefSample()
        self.result = LoopResult()
        self.u_a = limits.safe_current_a   # the last current written to the driver
        self.u_out_a = limits.safe_current_a
        self.y_m = math.nan
        self.t_s = 0.0
        self.latency = TimingHistogram()   # wake-up latency: woken minus deadline
        self.compute = TimingHistogram()   # woken to command written
        self.overshoot = TimingHistogram()  # how late the OS ended the clock's sleep (before its spin)
        self.running = False
        self.t0_s = math.nan               # clock time of cycle 0's deadline
        self.sleep_deadline_s = 0.0        # deadline being slept towards; 0 while computing
        self.last_cycle_end_s = math.nan   # clock time when the last cycle finished
        self._rec_controller = controller
        self._rec_nan_terms = (math.nan,) * len(controller.term_names)

    def set_controller(self, controller: Controller) -> None:
        """Make `controller` active (the supervisor calls this between read and update)."""
        self.controller = controller
        self.ctl_id = controller_id(controller.name)

    def _fault(self, cycle: int, t_s: float, cause: str) -> None:
        self.supervisor.latch(cycle, t_s, cause)
        self.result.fault = cause
        self.result.fault_cycle = cycle

    def _finish(self, t_s: float, x_true_m: float, force_n: float) -> None:
        """Valve to the safe current, disabled, and that command recorded. Never raises."""
        sup = self.supervisor
        if sup.state != FAULT:
            sup.state = STOPPING
        self.u_a = self.u_out_a = self.limits.safe_current_a
        try:
            self.driver.write(self.u_a, False)
        except DriverError:
            pass
        if self.sink is not None:
            self.sink.record(t_s, self.ref, self.y_m, x_true_m, force_n, math.nan, self.u_a,
                             self.ctl_id, sup.state, self.result.overruns, math.nan, math.nan, _NO_TERMS,
                             sup.runaway_code)

    def run(self, duration_s: float) -> LoopResult:
        """Run for `duration_s` of loop time (round(duration / period) periods; inf: until stopped)."""
        period = self.period_s
        n_slots = _FOREVER if math.isinf(duration_s) else int(round(duration_s / period))
        limit = self.limits.current_limit_a
        safe = self.limits.safe_current_a
        ref = self.ref
        res = self.result
        rec = self.recorder
        sink = self.sink
        truth = self.truth
        drv = self.driver
        sup = self.supervisor
        runaway = sup.runaway
        checks = self.checks
        shaper = self.output_limits
        timing_check = self.timing_check
        clock = self.clock
        now = clock.now
        lat_hist = self.latency
        cmp_hist = self.compute
        os_hist = self.overshoot
        os_clock = clock if hasattr(clock, "sleep_overshoot_s") else None
        isfinite = math.isfinite
        nan = math.nan
        x_true = force = nan

        sup.request_arm()
        ctl = self.controller
        reference = self.reference
        self.running = True
        t0 = now()
        self.t0_s = t0
        t = 0.0
        j = 0  # index of the scheduled slot; skipped slots advance it without a cycle
        k = 0
        dt = period
        dt_max = _MAX_GAP_PERIODS * period
        t_dev = math.nan  # device timestamp of the previous feedback
        new_sample = True
        held_ctl: Controller | None = None  # the controller whose last output `u_held` is
        u_held = nan
        wake = t0
        try:
            while j < n_slots:
                lat = wake - (t0 + j * period)
                lat_hist.add(lat)
                t = j * period
                self.t_s = t
                cause = None
                try:
                    fb = drv.read()
                    y = fb.position_m
                    # The controller integrates over the device time between the samples it
                    # is given (more than a period after an overrun or a late frame); without
                    # a new sample it is not stepped at all, or its observers would run ahead.
                    gap = fb.device_time_s - t_dev
                    new_sample = gap != 0.0
                    dt = gap if 0.0 < gap <= dt_max else period
                    t_dev = fb.device_time_s
                    # --- feedback checks: the one place where feedback is judged ---
                    for check in checks:
                        cause = check(fb, t, self.u_a)
                        if cause is not None:
                            break
                except DriverError as exc:
                    y = nan
                    cause = f"link: {exc}"
                if cause is None:
                    sup.healthy_cycles += 1
                else:
                    sup.healthy_cycles = 0
                    sup.last_cause = cause
                self.y_m = y
                reference.sample(t, ref)
                if cause is not None and sup.state != FAULT:
                    self._fault(k, t, cause)
                    if sup.stop_on_fault:
                        break
                if sup.pending:
                    sup.commit(self, k, t, y)
                    ctl = self.controller
                    reference = self.reference
                    if sup.state == STOPPING:
                        break

                state = sup.state
                u_cmd = nan
                terms = _NO_TERMS
                if (state == ARMED or state == RUNNING) and not new_sample and ctl is held_ctl:
                    u_cmd = u_held  # no new sample: the command computed on the last one stands
                    terms = ctl.terms()
                elif state == ARMED or state == RUNNING:
                    try:
                        u_cmd = ctl.update(ref, y, self.u_a, dt)
                        failure = None if isfinite(u_cmd) else u_cmd
                    except Exception as exc:  # noqa: BLE001 - any controller failure goes to the fallback
                        failure = exc
                    if failure is not None:
                        u_cmd = sup.controller_failed(self, k, t, y, failure)
                        ctl = self.controller
                        if sup.state == FAULT:
                            res.fault = sup.fault
                            res.fault_cycle = k
                            if sup.stop_on_fault:
                                break
                    # --- runaway supervision: is the active controller still following? ---
                    if runaway is not None and sup.state != FAULT and runaway.check(
                            ref.x_m, y, ctl.innovation_m(), t):
                        u_cmd = sup.runaway_tripped(self, k, t, y, runaway.code)
                        ctl = self.controller
                        if sup.state == FAULT:
                            res.fault = sup.fault
                            res.fault_cycle = k
                            if sup.stop_on_fault:
                                break
                    u_held = u_cmd
                    held_ctl = ctl
                    state = sup.state
                    if state != FAULT:
                        terms = ctl.terms()
                if state == ARMED or state == RUNNING:
                    # --- output limits: the one place where the command is shaped ---
                    if shaper is None:
                        u = limit if u_cmd > limit else (-limit if u_cmd < -limit else u_cmd)
                    else:
                        u = shaper.apply(u_cmd, y, self.u_a)
                    enable = True
                else:
                    u = safe
                    enable = False
                self.u_out_a = u   # commanded this cycle, whether or not the write gets through
                try:
                    drv.write(u, enable)
                except DriverError as exc:
                    if sup.state != FAULT:
                        self._fault(k, t, f"link: {exc}")
                        if sup.stop_on_fault:
                            break
                else:
                    self.u_a = u
                    if state == ARMED:
                        sup.state = RUNNING
                compute = now() - wake
                cmp_hist.add(compute)

                if truth is not None:
                    x_true, force = truth()
                if rec is not None:
                    rec.record(t, ref, y, x_true, force, u_cmd, u,
                               terms if ctl is self._rec_controller and terms else self._rec_nan_terms)
                if sink is not None:
                    sink.record(t, ref, y, x_true, force, u_cmd, u, self.ctl_id, state, res.overruns,
                                lat, compute, terms, sup.runaway_code)
                k += 1
                res.cycles = k
                j += 1
                end = now()
                self.last_cycle_end_s = end
                late = end - (t0 + j * period)
                missed = 0
                if late > 0.0:
                    missed = int(late // period) + 1
                    res.overruns += missed
                    j += missed
                if timing_check is not None:
                    cause = timing_check(missed)
                    if cause is not None and sup.state != FAULT:
                        self._fault(k - 1, t, cause)  # the next cycle sends the safe current
                        if sup.stop_on_fault:
                            break
                deadline = t0 + j * period
                self.sleep_deadline_s = deadline
                wake = clock.sleep_until(deadline)
                self.sleep_deadline_s = 0.0
                if wake is None:  # a Clock that does not report its wake-up time
                    wake = now()
                if os_clock is not None:
                    os_hist.add(os_clock.sleep_overshoot_s)
            else:
                t = j * period
        except BaseException:
            res.cycles = k
            self._finish(t, x_true, force)  # valve safe even when an error escapes the cycle
            raise
        finally:
            self.running = False
            self.sleep_deadline_s = 0.0
        res.cycles = k
        self._finish(t, x_true, force)
        return res


class SlackGate:
    """Lets a non-real-time thread run a short burst while the loop sleeps.

    A Python thread that holds the interpreter lock when the loop wakes delays it.
    `wait(budget_s)` returns when the loop has just gone to sleep with at least
    `budget_s` before its sleep ends (the spin margin is not counted as free), or at
    once when the loop is not running on a wall clock, or after `max_wait_s` (a
    starving helper must still make progress).
    """

    def __init__(self, loop: ControlLoop, *, max_wait_s: float = 0.05) -> None:
        self.loop = loop
        self.max_wait_s = max_wait_s

    def wait(self, budget_s: float) -> None:
        loop = self.loop
        clock = loop.clock
        if not clock.realtime:
            return
        spin = getattr(clock, "spin_s", 0.0)
        give_up = time.monotonic() + self.max_wait_s
        while loop.running:
            now = time.monotonic()
            deadline = loop.sleep_deadline_s
            if deadline > 0.0 and deadline - spin - now >= budget_s:
                return
            if now >= give_up:
                return
            # Busy, or too little time left: look again just after the next cycle should be done.
            nap = deadline - now + 0.2 * loop.period_s if deadline > 0.0 else 0.1 * loop.period_s
            time.sleep(min(max(nap, 20e-6), give_up - now))
