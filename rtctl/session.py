"""Assembly of a run: config + scenario + controller name -> driver, loop, result, metrics."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from drivers.loopback import LoopbackDriver
from rtctl import metrics
from rtctl.clock import Clock, MonotonicClock, SimClock
from rtctl.config import Config
from rtctl.controllers import make_controller
from rtctl.loop import ControlLoop, LoopResult
from rtctl.scenario import Scenario, make_reference
from rtctl.telemetry import ArrayRecorder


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

    def summary(self) -> dict[str, Any]:
        """The JSON-able summary `rtctl hil --json` prints."""
        out: dict[str, Any] = {"controller": self.controller, "scenario": self.scenario.name,
                               "rate_hz": self.rate_hz}
        out.update(self.metrics)
        out.update(cycles=self.result.cycles, overruns=self.result.overruns,
                   end_stop_hits=self.end_stop_hits, fault=self.result.fault)
        return out


def evaluate(scenario: Scenario, rec: ArrayRecorder, resolution_m: float) -> dict[str, Any]:
    """The scenario's metrics on the measured position, in engineering units."""
    t, y, r, u = (rec.column(c) for c in ("t_s", "y_meas_m", "x_ref_m", "u_a"))
    if len(t) < 2:
        return {}
    if scenario.step is not None:
        s = scenario.step
        m = metrics.step_metrics(t, y, r, u, t_step_s=s.t_step_s, y0_m=s.y0_m, target_m=s.target_m,
                                 resolution_m=resolution_m, final_window_s=scenario.final_window_s)
    else:
        m = metrics.tracking_metrics(t, y, r, u, t_from_s=scenario.tracking_from_s)
    return metrics.report(m)


def run_hil(config: Config, scenario: Scenario, controller: str, *, rate_hz: float | None = None,
            duration_s: float | None = None, realtime: bool = False,
            clock: Clock | None = None) -> HilRun:
    """Close the loop on the loopback plant; simulated clock unless `realtime`."""
    rate = rate_hz if rate_hz is not None else config.loop.rate_hz
    period = 1.0 / rate
    duration = duration_s if duration_s is not None else scenario.duration_s
    driver = LoopbackDriver(config.plant, config.encoder, period, scenario.disturbance,
                            scenario.initial_position_m)
    ctl = make_controller(controller, config, period)
    reference = make_reference(scenario.reference, period)
    rec = ArrayRecorder(int(round(duration * rate)) + 1, ctl.term_names)
    if clock is None:
        clock = MonotonicClock() if realtime else SimClock()
    loop = ControlLoop(driver, ctl, reference, clock, period_s=period, limits=config.limits,
                       recorder=rec, truth=driver.truth)
    driver.open()
    try:
        result = loop.run(duration)
    finally:
        driver.close()
    run = HilRun(controller, scenario, rate, result, rec, driver.plant.end_stop_hits)
    run.metrics = evaluate(scenario, rec, config.encoder.resolution_m)
    return run

