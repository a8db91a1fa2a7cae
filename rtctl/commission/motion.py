"""The steps that move the piston, through the host's own driver at the loop's rate:
current polarity and encoder direction (a pulse pair), the encoder's zero (homing to the
retracted end stop), the null bias at standstill, a jog within the stroke window.

The driver is opened raw (current_sign, position_sign 1, no offset): each step measures the
wiring as it is and applies what the earlier steps found itself. Every current is clamped
to i_c (limits.Limits.current_limit_a). docs/commissioning.md gives each step's numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rtctl.commission.limits import LAG_TAUS, PULSE_TRAVEL_M, Limits
from rtctl.core.units import MA, MM
from rtctl.drivers.base import DriverIOError
from rtctl.drivers.wire.protocol import FAULT_END_STOP, FAULT_WATCHDOG


class CommissionError(Exception):
    """A step found the rig not as it must be; the message says what to look at."""


@dataclass
class Wiring:
    """What the steps found so far (the host's corrections, as the driver options take them)."""

    current_sign: int = 1
    position_sign: int = 1
    offset_m: float = 0.0


class Rig:
    """The device through the raw driver, one command per loop period on absolute deadlines."""

    def __init__(self, driver, limits: Limits, wiring: Wiring, spool_s: float) -> None:
        from rtctl.runtime.clock import MonotonicClock

        self.driver, self.lim, self.w, self.spool_s = driver, limits, wiring, spool_s
        self.res_m = driver.status().extra["resolution_m"]
        self.clock = MonotonicClock()
        self.deadline = self.clock.now()
        self.faults = 0
        self.integral_a = 0.0   # the hold's integral: carried from one hold to the next (it is the null)

    def counts(self) -> float:
        return self.driver.feedback.position_m / self.res_m

    def x_m(self) -> float:
        """The position in the corrected frame: 0 at the retracted stop, + on extension."""
        return self.w.position_sign * self.driver.feedback.position_m + self.w.offset_m

    def cycle(self, current_a: float, enable: bool = True) -> None:
        """Read, command `current_a` (corrected frame, clamped to i_c), wait for the next period."""
        fb = self.driver.read()
        self.faults = fb.device_faults
        if fb.device_faults & FAULT_WATCHDOG:
            raise DriverIOError("the device's watchdog tripped: the host left it without commands "
                                "(a stalled host; see the real-time step)")
        lim = self.lim.current_limit_a
        self.driver.write(self.w.current_sign * max(-lim, min(lim, current_a)), enable)
        self.deadline += self.lim.period_s
        now = self.clock.now()
        if now > self.deadline + self.lim.period_s:
            self.deadline = now         # skip ahead, as the loop does
        self.clock.sleep_until(self.deadline)

    def run(self, seconds: float, current_a: float | Callable[[], float]) -> None:
        for _ in range(max(1, round(seconds / self.lim.period_s))):
            self.cycle(current_a() if callable(current_a) else current_a)

    def hold(self, target_m: float, seconds: float, until: Callable[[], bool] | None = None,
             record: list[float] | None = None) -> bool:
        """The safe action's hold law (k_p, k_i, clamp i_c) around `target_m` in the corrected
        frame, for `seconds` or until `until()`; the integral takes up the null bias."""
        lim = self.lim
        for _ in range(max(1, round(seconds / lim.period_s))):
            e = target_m - self.x_m()
            self.integral_a = max(-lim.current_limit_a, min(lim.current_limit_a, self.integral_a
                                                             + lim.hold_integral_a_per_m_s * e * lim.period_s))
            i = lim.hold_gain_a_per_m * e + self.integral_a
            if record is not None:
                record.append(max(-lim.current_limit_a, min(lim.current_limit_a, i)))
            self.cycle(i)
            if until is not None and until():
                return True
        return until is None

    def stop(self) -> None:
        """enable = 0 for three spool lags: the device back to IDLE and its safe action."""
        for _ in range(max(3, round(LAG_TAUS * self.spool_s / self.lim.period_s))):
            self.cycle(0.0, enable=False)


def polarity(rig: Rig, moved: Callable[[], str]) -> dict:
    """+i_p then -i_p for t_p each (raw frame): the difference of the two travels is the
    pulse's own, the bias drift cancels. `moved()` is the operator's word on the first pulse."""
    lim = rig.lim
    settle = LAG_TAUS * rig.spool_s
    rig.run(settle, 0.0)
    c0 = rig.counts()
    rig.run(lim.pulse_s, lim.pulse_a)
    rig.run(settle, 0.0)
    c1 = rig.counts()
    rig.run(lim.pulse_s, -lim.pulse_a)
    rig.run(settle, 0.0)
    c2 = rig.counts()
    travel = ((c1 - c0) - (c2 - c1)) / 2 * rig.res_m
    if abs(travel) < PULSE_TRAVEL_M / 2:
        raise CommissionError(f"a {lim.pulse_a / MA:.3g} mA pulse moved the piston {travel / MM:.3f} mm (at least "
                              f"{PULSE_TRAVEL_M / MM:g} mm on any rig of the set): hydraulics on, valve amplifier "
                              f"enabled and wired (docs/commissioning.md)?")
    rig.stop()
    answer = moved()
    current_sign = 1 if answer == "extend" else -1
    rig.w.current_sign = current_sign
    rig.w.position_sign = (1 if travel > 0 else -1) * current_sign
    return {"pulse_ma": lim.pulse_a / MA, "pulse_s": lim.pulse_s, "travel_mm": travel / MM, "moved": answer,
            "current_sign": rig.w.current_sign, "position_sign": rig.w.position_sign}


def _stopped_at_stop(rig: Rig, window: list[float]) -> bool:
    """At the end stop (the device says so) and the reading still for three spool lags."""
    window.append(rig.counts())
    n = max(2, round(LAG_TAUS * rig.spool_s / rig.lim.period_s))
    return bool(rig.faults & FAULT_END_STOP) and len(window) >= n and max(window[-n:]) - min(window[-n:]) <= 1


def zero(rig: Rig) -> dict:
    """Home to the retracted end stop at -i_c (corrected frame): the offset that reads 0 there;
    then back to mid-stroke under the hold."""
    lim = rig.lim
    window: list[float] = []
    steps = round(lim.home_timeout_s / lim.period_s)
    for _ in range(steps):
        rig.cycle(-lim.current_limit_a)
        if _stopped_at_stop(rig, window):
            break
    else:
        raise CommissionError(f"no end stop within {lim.home_timeout_s:.1f} s at {lim.current_limit_a / MA:g} mA "
                              f"(the slowest rig of the set would have reached it)")
    counts = window[-1]
    rig.w.offset_m = -rig.w.position_sign * counts * rig.res_m
    mid = lim.stroke_m / 2
    if not rig.hold(mid, lim.home_timeout_s + lim.settle_s, until=lambda: abs(rig.x_m() - mid) <= lim.position_tol_m):
        raise CommissionError(f"did not get back to mid-stroke from the end stop (at {rig.x_m() / MM:.2f} mm)")
    return {"counts_at_stop": counts, "position_offset_mm": rig.w.offset_m / MM}


def null_bias(rig: Rig) -> dict:
    """Hold mid-stroke for the settling time, then the mean current over as long again: at
    standstill the valve's flow is what the spring's load leaks past the piston, so that
    current less the model's spring current (Ctl k x / (Ap^2 K_v)) is minus the null bias."""
    lim = rig.lim
    mid = lim.stroke_m / 2
    rig.hold(mid, lim.settle_s)
    record: list[float] = []
    xs: list[float] = []
    rig.hold(mid, lim.average_s, until=lambda: bool(xs.append(rig.x_m())), record=record)
    mean = sum(record) / len(record)
    spring_a = lim.spring_current_a_per_m * sum(xs) / len(xs)
    spread = max(xs) - min(xs)
    if abs(mean) >= lim.current_limit_a:
        raise CommissionError(f"the hold needs {mean / MA:.3g} mA at standstill, the clamp's whole "
                              f"{lim.current_limit_a / MA:g} mA: a load on the nozzle, or the valve far off null")
    bias = spring_a - mean
    return {"null_bias_ma": bias / MA, "safe_current_ma": -bias / MA, "hold_current_ma": mean / MA,
            "spring_current_ma": spring_a / MA, "averaged_s": lim.average_s, "position_spread_mm": spread / MM}


def jog(rig: Rig) -> dict:
    """mid + w, mid - w, mid under the hold: each reached within the tolerance in the slowest
    rig's time (2 w at K_v,lo (i_c - b_max), plus the settling time)."""
    lim = rig.lim
    mid, w = lim.stroke_m / 2, lim.jog_window_m
    t_max = 2 * w / (lim.velocity_gain_lo_m_s_per_a * (lim.current_limit_a - lim.bias_max_a)) + lim.settle_s
    reached = []
    for target in (mid + w, mid - w, mid):
        n = 0

        def there() -> bool:
            nonlocal n
            n += 1
            return abs(rig.x_m() - target) <= lim.position_tol_m
        if not rig.hold(target, t_max, until=there):
            raise CommissionError(f"jog to {target / MM:.1f} mm: at {rig.x_m() / MM:.2f} mm after {t_max:.1f} s")
        reached.append(round(n * lim.period_s, 3))
    rig.hold(mid, lim.settle_s)
    return {"window_mm": [(mid - w) / MM, (mid + w) / MM], "reached_s": reached, "final_mm": rig.x_m() / MM}
