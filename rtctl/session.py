"""Assembly of a run: config + scenario + controller name -> driver, loop, result, metrics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from rtctl.drivers.base import Feedback
from rtctl.drivers.faults import FaultSpec
from rtctl.drivers.loopback import ENABLED, LoopbackDriver
from rtctl import metrics
from rtctl.clock import Clock, MonotonicClock, SimClock
from rtctl.config import Config
from rtctl.controllers import make_controller
from rtctl.loop import ControlLoop, LoopResult
from rtctl.safety import RunawayMonitor, SafetyMonitor
from rtctl.schema import ConfigError
from rtctl.scenario import Scenario, make_reference
from rtctl.supervisor import FAULT, STATE_NAMES, Event, Supervisor
from rtctl.telemetry import ArrayRecorder
from rtctl.telemetry_writer import TelemetryRing, log_ring

# The recorder holds every cycle in memory (~20 float64 columns): an hour at 1 kHz is ~600 MB.
MAX_RECORDED_CYCLES = 4_000_000


@dataclass
class HilRun:
    """The outcome of one HIL run: the loop's counts, the log, and the metrics."""

    controller: str
    scenario: Scenario
    rate_hz: float
    result: LoopResult
    recorder: ArrayRecorder
    end_stop_hits: int
    metrics: dict[str, Any] = field(default_factory=dict)
    faults: list[dict[str, Any]] = field(default_factory=list)   # one per injected fault
    final_state: str = ""
    events: list[Event] = field(default_factory=list)            # the supervisor's log
    soft_limit_contacts: int = 0          # cycles in which the soft stroke rule clipped the command
    runaway: dict[str, Any] | None = None  # the first runaway trip: cause, cycle, t_s, controller
    fallback: dict[str, Any] | None = None  # the last hand-over to the fallback: controller, cause, cycle
    fallback_active: bool = False           # the fallback was in charge at the end (not in fault)
    ring: TelemetryRing | None = None    # with log=True: every cycle in the daemon's log columns

    def summary(self) -> dict[str, Any]:
        """The JSON-able summary `rtctl hil --json` prints."""
        out: dict[str, Any] = {"controller": self.controller, "scenario": self.scenario.name,
                               "rate_hz": self.rate_hz}
        out.update(self.metrics)
        out.update(cycles=self.result.cycles, overruns=self.result.overruns,
                   end_stop_hits=self.end_stop_hits, soft_limit_contacts=self.soft_limit_contacts,
                   runaway=self.runaway, fallback_active=self.fallback_active,
                   fallback=self.fallback, fault=self.result.fault)
        if self.faults:
            out.update(faults=self.faults)
        out.update(final_state=self.final_state)
        return out


class _Tripwire:
    """The safety hooks, noting the device cycle at which one first returned a cause."""

    __slots__ = ("monitor", "driver", "cycle")

    def __init__(self, monitor: SafetyMonitor, driver: LoopbackDriver) -> None:
        self.monitor = monitor
        self.driver = driver
        self.cycle = -1

    def __call__(self, fb: Feedback, t_s: float, u_last_a: float) -> str | None:
        cause = self.monitor(fb, t_s, u_last_a)
        if cause is not None and self.cycle < 0:
            self.cycle = self.driver.cycle
        return cause

    def timing(self, missed_periods: int) -> str | None:
        cause = self.monitor.timing(missed_periods)
        if cause is not None and self.cycle < 0:
            self.cycle = self.driver.cycle   # noticed at the end of the late cycle
        return cause

    def reset(self) -> None:
        self.monitor.reset()
        self.cycle = -1


def fault_report(driver: LoopbackDriver, cause: str | None, detected_cycle: int) -> list[dict[str, Any]]:
    """Each injected fault: when it started, and, for the one the latched fault followed,
    its cause, the device cycle of detection and the cycles to the safe current."""
    events = driver.schedule.events
    applied = [e for e in events if 0 <= e.applied_cycle <= detected_cycle] if cause else []
    culprit = max(applied, key=lambda e: e.applied_cycle) if applied else None
    out = []
    for e in events:
        row: dict[str, Any] = {
            "fault": e.spec.name, "at_s": e.spec.start_s,
            "duration_s": e.spec.duration_s if math.isfinite(e.spec.duration_s) else None,
            "injected_cycle": e.applied_cycle if e.applied_cycle >= 0 else None,
            "cause": None, "cycle": None, "cycles_to_detect": None, "cycles_to_safe": None,
            "safe_after_detection": None}
        if e is culprit:
            safe = driver.safe_cycle
            row.update(cause=cause, cycle=detected_cycle, cycles_to_detect=detected_cycle - e.applied_cycle,
                       cycles_to_safe=safe - e.applied_cycle if safe >= 0 else None,
                       safe_after_detection=safe - detected_cycle if safe >= 0 else None)
        out.append(row)
    return out


def evaluate(scenario: Scenario, rec: ArrayRecorder, resolution_m: float,
             current_limit_a: float | None = None) -> dict[str, Any]:
    """The scenario's metrics on the measured position, in engineering units, with the
    final-window figures (`metrics.FinalWindowMetrics`) and the encoder resolution they are
    read against (`encoder_resolution_mm`)."""
    t, y, r, u = (rec.column(c) for c in ("t_s", "y_meas_m", "x_ref_m", "u_a"))
    if len(t) < 2:
        return {}
    if scenario.step is not None:
        s = scenario.step
        m = metrics.step_metrics(t, y, r, u, t_step_s=s.t_step_s, y0_m=s.y0_m, target_m=s.target_m,
                                 resolution_m=resolution_m, final_window_s=scenario.final_window_s)
        fw = metrics.final_window_metrics(t, y, r, u, t_from_s=s.t_step_s,
                                          final_window_s=scenario.final_window_s,
                                          current_limit_a=current_limit_a, resolution_m=resolution_m,
                                          y0_m=s.y0_m, target_m=s.target_m)
    else:
        m = metrics.tracking_metrics(t, y, r, u, t_from_s=scenario.tracking_from_s)
        fw = metrics.final_window_metrics(t, y, r, u, t_from_s=scenario.tracking_from_s,
                                          final_window_s=scenario.final_window_s,
                                          current_limit_a=current_limit_a, resolution_m=resolution_m)
    out: dict[str, Any] = metrics.report(m)
    out.update(metrics.report(fw))
    out["encoder_resolution_mm"] = resolution_m * 1e3
    return out


def run_hil(config: Config, scenario: Scenario, controller: str, *, rate_hz: float | None = None,
            duration_s: float | None = None, realtime: bool = False,
            clock: Clock | None = None, faults: Sequence[FaultSpec] = (), log: bool = False) -> HilRun:
    """Close the loop on the loopback plant, with the config's safety checks and limits and
    the `faults` injected; simulated clock unless `realtime`. With `log`, every cycle also
    goes to `HilRun.ring` in the columns of the daemon's log (one log format for both)."""
    rate = rate_hz if rate_hz is not None else config.loop.rate_hz
    period = 1.0 / rate
    duration = duration_s if duration_s is not None else scenario.duration_s
    if clock is None:
        clock = MonotonicClock() if realtime else SimClock()
    run_clock = clock

    def stall(seconds: float) -> None:  # an injected overrun costs the loop's clock that long
        run_clock.sleep_until(run_clock.now() + seconds)

    try:
        driver = LoopbackDriver(config.plant, config.encoder, period, scenario.disturbance,
                                scenario.initial_position_m, faults=faults,
                                safe_current_a=config.limits.safe_current_a, stall=stall)
    except ValueError as exc:  # the plant cannot be stepped at this rate (its sub-step bound)
        raise ConfigError(f"{config.source}: plant at {rate:g} Hz: {exc}") from None
    safety = _Tripwire(SafetyMonitor(config, period), driver)
    ctl = make_controller(controller, config.controllers, config.model, period, config.limits.current_limit_a)
    reference = make_reference(scenario.reference, period)
    # after the config's own checks, so that a bad config is reported first
    start = scenario.step.t_step_s if scenario.step is not None else scenario.tracking_from_s
    if duration <= start + 2.0 * period:
        raise ConfigError(f"duration {duration:g} s ends before the evaluation of scenario "
                          f"{scenario.name} starts (t = {start:g} s)")
    cycles = int(round(duration * rate)) + 1
    if cycles > MAX_RECORDED_CYCLES:
        raise ConfigError(f"{duration:g} s at {rate:g} Hz is {cycles} cycles, more than the {MAX_RECORDED_CYCLES} "
                          "a run records; shorten the duration or lower the rate")
    rec = ArrayRecorder(cycles, ctl.term_names)
    ring = log_ring(cycles + 7) if log else None
    # After a fault the loop runs on with the valve safe: the latch holds to the end. The
    # fallback is the daemon's (`daemon.fallback_controller`), so that HIL shows what the
    # daemon would do.
    fb_name = config.daemon.fallback_controller
    fallback = (make_controller(fb_name, config.controllers, config.model, period, config.limits.current_limit_a)
                if fb_name is not None else None)
    sup = Supervisor(stop_on_fault=False, fallback=fallback,
                     runaway=RunawayMonitor(safety.monitor.cfg, period))
    loop = ControlLoop(driver, ctl, reference, clock, period_s=period, limits=config.limits,
                       recorder=rec, truth=driver.truth, supervisor=sup, checks=(safety,),
                       output_limits=safety.monitor.limits, timing_check=safety.timing, sink=ring)
    driver.open()
    try:
        result = loop.run(duration)
        if result.fault is not None and driver.device_state == ENABLED:
            driver.coast(driver.watchdog_s + 2 * period)   # the safe command did not get through
    finally:
        driver.close()
    run = HilRun(controller, scenario, rate, result, rec, driver.plant.end_stop_hits,
                 final_state=STATE_NAMES[sup.state],
                 soft_limit_contacts=safety.monitor.limits.soft_stroke_cycles,
                 runaway=sup.first_runaway, fallback=sup.fallback_info,
                 fallback_active=sup.fallback_info is not None and sup.state != FAULT,
                 ring=ring)
    while not sup.events.empty():
        run.events.append(sup.events.get_nowait())
    detected = safety.cycle if safety.cycle >= 0 else (
        round(sup.fault_t_s / period) if result.fault is not None else -1)   # a link failure
    run.faults = fault_report(driver, result.fault, detected)
    run.metrics = evaluate(scenario, rec, config.encoder.resolution_m, config.limits.current_limit_a)
    return run

