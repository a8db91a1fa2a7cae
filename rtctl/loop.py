"""The fixed-rate control loop: one code path for HIL, faster-than-real-time and the test bed.

    driver.read() -> checks -> controller.update() -> limits -> driver.write() -> record -> sleep

Only the driver and the clock differ between modes. Deadlines are absolute; a cycle that
finishes late counts the periods it missed as overruns and skips them (no catch-up burst).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from drivers.base import Driver, DriverError
from rtctl.clock import Clock
from rtctl.config import LimitsConfig
from rtctl.controllers.base import Controller
from rtctl.reference import Reference, RefSample
from rtctl.telemetry import ArrayRecorder

Truth = Callable[[], tuple[float, float]]


@dataclass(slots=True)
class LoopResult:
    """What a run did: counts, and the fault that stopped it (None when it ran to the end)."""

    cycles: int = 0
    overruns: int = 0
    fault: str | None = None
    fault_cycle: int = -1


class ControlLoop:
    """Runs `controller` on `driver` at a fixed period on `clock`."""

    def __init__(self, driver: Driver, controller: Controller, reference: Reference, clock: Clock,
                 *, period_s: float, limits: LimitsConfig, recorder: ArrayRecorder | None = None,
                 truth: Truth | None = None) -> None:
        self.driver = driver
        self.controller = controller
        self.reference = reference
        self.clock = clock
        self.period_s = period_s
        self.limits = limits
        self.recorder = recorder
        self.truth = truth
        self.ref = RefSample()
        self.result = LoopResult()
        self.u_a = limits.safe_current_a

    def _safe(self) -> None:
        """Valve to the safe current, disabled. Never raises."""
        self.u_a = self.limits.safe_current_a
        try:
            self.driver.write(self.u_a, False)
        except DriverError:
            pass

    def _fault(self, cycle: int, cause: str) -> None:
        self._safe()
        self.result.fault = cause
        self.result.fault_cycle = cycle

    def run(self, duration_s: float) -> LoopResult:
        """Run for `duration_s` of loop time: round(duration / period) periods."""
        n_slots = int(round(duration_s / self.period_s))
        period = self.period_s
        limit = self.limits.current_limit_a
        ref = self.ref
        res = self.result
        rec = self.recorder
        truth = self.truth
        ctl = self.controller
        drv = self.driver
        nan = math.nan

        try:
            fb = drv.read()
        except DriverError as exc:
            self._fault(0, f"link: {exc}")
            return res
        if not math.isfinite(fb.position_m):
            self._fault(0, "feedback: no valid encoder position at start")
            return res
        self.reference.sample(0.0, ref)
        ctl.reset(ref, fb.position_m, self.u_a)

        t0 = self.clock.now()
        j = 0  # index of the scheduled slot; skipped slots advance it without a cycle
        k = 0
        while j < n_slots:
            t = j * period
            try:
                fb = drv.read()
            except DriverError as exc:
                self._fault(k, f"link: {exc}")
                break
            y = fb.position_m
            if not math.isfinite(y):
                self._fault(k, f"feedback: non-finite encoder position ({y})")
                break
            self.reference.sample(t, ref)
            u_cmd = ctl.update(ref, y, self.u_a, period)
            if not math.isfinite(u_cmd):
                self._fault(k, f"controller {ctl.name}: non-finite output ({u_cmd})")
                break
            u = limit if u_cmd > limit else (-limit if u_cmd < -limit else u_cmd)
            try:
                drv.write(u, True)
            except DriverError as exc:
                self._fault(k, f"link: {exc}")
                break
            self.u_a = u
            if rec is not None:
                x_true, force = truth() if truth is not None else (nan, nan)
                rec.record(t, ref, y, x_true, force, u_cmd, u, ctl.terms())
            k += 1
            j += 1
            late = self.clock.now() - (t0 + j * period)
            if late > 0.0:
                missed = int(late // period) + 1
                res.overruns += missed
                j += missed
            self.clock.sleep_until(t0 + j * period)
        res.cycles = k
        if res.fault is None:
            self._safe()
        return res
