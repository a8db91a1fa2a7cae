"""Assembly of a run: config + scenario + controller name -> driver, loop, result, metrics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from rtctl.hil.plant.faults import FaultSpec
from rtctl.drivers.backends.loopback import ENABLED, LoopbackDriver
from rtctl.studies import metrics
from rtctl.studies.host_faults import inject_host_faults
from rtctl.runtime.clock import Clock, MonotonicClock, SimClock
from rtctl.config import Config, LimitsConfig
from rtctl.controllers import make_controller
from rtctl.controllers.base import Controller
from rtctl.runtime.loop import ControlLoop, LoopResult
from rtctl.reference import Reference
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.runtime.safety import SafetyMonitor
from rtctl.core.fault import Fault
from rtctl.core.schema import ConfigError
from rtctl.reference.scenario import Scenario, make_reference
from rtctl.runtime.supervisor import FAULT, STATE_NAMES, Event, Supervisor
from rtctl.telemetry.records import ArrayRecorder
from rtctl.telemetry.writer import TelemetryRing, log_ring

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
                   fallback=self.fallback,
                   fault=str(self.result.fault) if self.result.fault is not None else None)
        if self.faults:
            out.update(faults=self.faults)
        out.update(final_state=self.final_state)
        return out


class FirstDetection:
    """The safety monitor's `on_trip`: notes the device cycle at which a hook first returned a cause."""

    __slots__ = ("driver", "cycle")

    def __init__(self, driver: LoopbackDriver) -> None:
        self.driver = driver
        self.cycle = -1

    def __call__(self) -> None:
        if self.cycle < 0:
            self.cycle = self.driver.cycle   # a timing fault: noticed at the end of the late cycle


def fault_report(driver: LoopbackDriver, fault: Fault | None, detected_cycle: int) -> list[dict[str, Any]]:
    """Each injected fault: when it started, and, for the one the latched fault followed,
    its cause, the device cycle of detection and the cycles to the safe current."""
    events = driver.schedule.events
    applied = [e for e in events if 0 <= e.applied_cycle <= detected_cycle] if fault is not None else []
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
            row.update(cause=str(fault), code=fault.code, cycle=detected_cycle, cycles_to_detect=detected_cycle - e.applied_cycle,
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


def hil_loop(driver: LoopbackDriver, controller: Controller, reference: Reference, clock: Clock, *,
             period_s: float, limits: LimitsConfig, recorder: ArrayRecorder,
             safety: SafetyMonitor | None = None, supervisor: Supervisor | None = None,
             sink: TelemetryRing | None = None) -> ControlLoop:
    """The one assembly of a loop on the loopback plant. With `safety`, its checks, output
    limits and timing check are the loop's hooks; without, the loop's defaults (the position
    is finite, a plain clamp to the current limit: a tuning study)."""
    if safety is None:
        return ControlLoop(driver, controller, reference, clock, period_s=period_s, limits=limits,
                           recorder=recorder, supervisor=supervisor, sink=sink)
    return ControlLoop(driver, controller, reference, clock, period_s=period_s, limits=limits,
                       recorder=recorder, supervisor=supervisor, checks=(safety,),
                       output_limits=safety.limits, timing_check=safety.timing, sink=sink)


def run_on_loopback(driver: LoopbackDriver, loop: ControlLoop, duration_s: float) -> LoopResult:
    """Open the plant, run the loop for `duration_s`, close. After a fault whose safe command
    did not get through, the plant coasts until its own watchdog has disabled the valve."""
    driver.open()
    try:
        result = loop.run(duration_s)
        if result.fault is not None and driver.device_state == ENABLED:
            driver.coast(driver.watchdog_s + 2 * loop.period_s)
    finally:
        driver.close()
    return result


def _loopback_for(config: Config, scenario: Scenario, rate_hz: float, faults: Sequence[FaultSpec],
                  clock: Clock) -> LoopbackDriver:
    """The config's plant with the scenario's disturbance and start, and `faults` injected."""

    def stall(seconds: float) -> None:  # an injected overrun costs the loop's clock that long
        clock.sleep_until(clock.now() + seconds)

    try:
        return LoopbackDriver(config.plant, config.encoder, 1.0 / rate_hz, scenario.disturbance,
                              scenario.initial_position_m, faults=faults,
                              safe_current_a=config.limits.safe_current_a,
                              safe_action=config.limits.safe_action, stall=stall)
    except ValueError as exc:  # the plant cannot be stepped at this rate (its sub-step bound)
        raise ConfigError(f"{config.source}: plant at {rate_hz:g} Hz: {exc}") from None


def _recorded_cycles(scenario: Scenario, duration_s: float, rate_hz: float, period_s: float) -> int:
    """Cycles a run of `duration_s` records; ConfigError when it cannot be evaluated or held."""
    start = scenario.step.t_step_s if scenario.step is not None else scenario.tracking_from_s
    if duration_s <= start + 2.0 * period_s:
        raise ConfigError(f"duration {duration_s:g} s ends before the evaluation of scenario "
                          f"{scenario.name} starts (t = {start:g} s)")
    cycles = int(round(duration_s * rate_hz)) + 1
    if cycles > MAX_RECORDED_CYCLES:
        raise ConfigError(f"{duration_s:g} s at {rate_hz:g} Hz is {cycles} cycles, more than the "
                          f"{MAX_RECORDED_CYCLES} a run records; shorten the duration or lower the rate")
    return cycles


def _daemon_supervisor(config: Config, period_s: float, safety: SafetyMonitor) -> Supervisor:
    """After a fault the loop runs on with the valve safe: the latch holds to the end. The
    fallback is the daemon's (`daemon.fallback_controller`), so that HIL shows what the
    daemon would do."""
    fb_name = config.daemon.fallback_controller
    fallback = (make_controller(fb_name, config.controllers, config.model, period_s, config.limits.current_limit_a)
                if fb_name is not None else None)
    return Supervisor(stop_on_fault=False, fallback=fallback,
                      runaway=RunawayMonitor(safety.cfg, period_s, safety.bounds))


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
    driver = _loopback_for(config, scenario, rate, faults, clock)
    detection = FirstDetection(driver)
    safety = SafetyMonitor(config, period, on_trip=detection, clock=clock)
    ctl = make_controller(controller, config.controllers, config.model, period, config.limits.current_limit_a)
    try:
        ctl = inject_host_faults(ctl, faults, lambda: driver.servo.time_s)
    except ValueError as exc:
        raise ConfigError(f"--inject: {exc}") from None
    reference = make_reference(scenario.reference, period)
    # after the config's own checks, so that a bad config is reported first
    cycles = _recorded_cycles(scenario, duration, rate, period)
    rec = ArrayRecorder(cycles, ctl.term_names)
    ring = log_ring(cycles + 7) if log else None
    sup = _daemon_supervisor(config, period, safety)
    loop = hil_loop(driver, ctl, reference, clock, period_s=period, limits=config.limits, recorder=rec,
                    safety=safety, supervisor=sup, sink=ring)
    run_on_loopback(driver, loop, duration)
    return _outcome(config, scenario, controller, rate, driver, loop, safety, detection.cycle, ring)


def _outcome(config: Config, scenario: Scenario, controller: str, rate_hz: float, driver: LoopbackDriver,
             loop: ControlLoop, safety: SafetyMonitor, detected_cycle: int,
             ring: TelemetryRing | None) -> HilRun:
    """The HilRun of a finished run: counts, supervisor's log, fault report and metrics."""
    sup, result, rec = loop.supervisor, loop.result, loop.recorder
    run = HilRun(controller, scenario, rate_hz, result, rec, driver.plant.end_stop_hits,
                 final_state=STATE_NAMES[sup.state],
                 soft_limit_contacts=safety.limits.soft_stroke_cycles,
                 runaway=sup.first_runaway, fallback=sup.fallback_info,
                 fallback_active=sup.fallback_info is not None and sup.state != FAULT,
                 ring=ring)
    while not sup.events.empty():
        run.events.append(sup.events.get_nowait())
    detected = detected_cycle if detected_cycle >= 0 else (
        round(result.fault.t_s / loop.period_s) if result.fault is not None else -1)   # a link failure
    run.faults = fault_report(driver, result.fault, detected)
    run.metrics = evaluate(scenario, rec, config.encoder.resolution_m, config.limits.current_limit_a)
    return run
