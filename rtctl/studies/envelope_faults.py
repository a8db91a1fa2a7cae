"""The fault-injection half of the envelope study: what each injected fault led to.

For one HIL run with a fault injected at t_f, `injection_outcome` reads the supervisor's record
and the simulator's true position: when the fault was first acted on (a runaway hand-over to
the fallback, or a latched fault: the valve safe and the device's safe action in charge), the
latency from the injection, and the nozzle's excursion after detection over the window the
study judges (10 s, or to the end of the run):

* latched fault (`outcome` "fault"): how far the true position moved from where it was when
  the device went safe (`safe_ms` after the injection; the safe action should hold it there),
* hand-over (`outcome` "fallback") or nothing acted on ("undetected"): how far the nozzle went
  beyond the span of where it was (at detection, or at the injection) and the reference over
  the window (the fallback should take it to the reference, not past it); the largest
  |r - x| is `tracking_error_mm`.

`detection_bound_s` is each kind's documented bound (docs/safety.md, "Fault injection").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from rtctl.hil.plant.faults import FaultSpec

if TYPE_CHECKING:
    from rtctl.config import Config
    from rtctl.studies.hil_run import HilRun

__all__ = ["WINDOW_S", "MOTION_FAULTS", "detection_bound_s", "injection_outcome"]

WINDOW_S = 10.0   # the nozzle is judged for this long after detection (the 10 s)

# Faults the host can only see in the motion they cause (no spoilt frame): judged by the
# runaway supervision; their bound depends on the move (docs/safety.md).
MOTION_FAULTS = frozenset({"freeze", "valve-stuck", "sign-error", "observer-divergence"})


def detection_bound_s(config: Config, kind: str, period_s: float) -> float:
    """The documented bound on the time from injection to detection (s); inf for none.

    * a spoilt frame (jump, clock-freeze, clock-rewind, nan) is judged on arrival: the frame
      of the next period, so 2 T (the injection falls anywhere in a period);
    * lost or repeated frames (stale, link-loss, rx-drop, dsp-stall): the blind-time bound,
      never beyond the DSP's watchdog, + 2 T;
    * an observer leaving the measurement: the innovation hold time + 2 T once it does, and
      it does within the spool lag of the law acting on it (3 tau_v,hi + delay_hi T);
    * a sign error, a stuck valve or a frozen reading during a move: the tracking bound's hold
      time (`runaway_error_ms`) after |r - y| exceeds its allowance; the allowance is reached
      within the lag (`runaway_error_lag_ms`) times ln(factor) after the move that shows it,
      so runaway_error + 3 lag + 2 T bounds it for a move the rig can make.
    """
    s = config.safety
    two = 2.0 * period_s
    if kind in ("jump", "clock-freeze", "clock-rewind", "nan"):
        return two
    if kind in ("stale", "link-loss", "rx-drop", "dsp-stall", "tx-drop"):
        return s.device_watchdog_s + two
    if kind == "observer-divergence":
        tau = config.plant.spool_time_constant_s * _set_high(config, "spool_time_constant_ms")
        delay = _set_high(config, "delay_samples", absolute=True)
        return s.runaway_innovation_s + 3.0 * tau + delay * period_s + two
    if kind in MOTION_FAULTS:
        return s.runaway_error_s + 3.0 * s.runaway_error_lag_s + two
    return math.inf


def _set_high(config: Config, name: str, *, absolute: bool = False) -> float:
    """The set's high edge of `name`: a factor (1 when absent), or its value when `absolute`."""
    for r in config.uncertainty.ranges:
        if r.name == name:
            return r.high
    return 0.0 if absolute else 1.0


def _safe_time(run: HilRun, spec: FaultSpec, period_s: float) -> float | None:
    """When the device went safe after the latched fault (its safe action in charge), if it did."""
    for row in run.faults:
        if row["fault"] == spec.name and row.get("cycles_to_safe") is not None:
            return (row["injected_cycle"] + row["cycles_to_safe"]) * period_s
    return None


def injection_outcome(config: Config, run: HilRun, spec: FaultSpec) -> dict[str, Any]:
    """Detection, latency and the nozzle's excursion after detection (mm), as the docstring says."""
    rec = run.recorder
    t, x, r = (np.asarray(rec.column(c)) for c in ("t_s", "x_true_m", "x_ref_m"))
    period = 1.0 / run.rate_hz
    t_f = spec.start_s
    candidates = []
    if run.runaway is not None:
        candidates.append((float(run.runaway["t_s"]), "fallback"))
    if run.result.fault is not None:
        candidates.append((float(run.result.fault.t_s), "fault"))
    early = [c for c in candidates if c[0] < t_f - period]
    later = sorted(c for c in candidates if c[0] >= t_f - period)
    bound = detection_bound_s(config, spec.name, period)
    lo, hi = config.safety.soft_stroke_min_m, config.safety.soft_stroke_max_m
    before = x[t < t_f]
    # the rig failed its scenario before the fault (it cannot hold the load): not the fault's doing
    early = bool(early) or bool(before.size and (before.min() < lo or before.max() > hi))
    out: dict[str, Any] = {"fault": spec.name, "at_s": t_f, "bound_ms": bound * 1e3, "early": early}
    if later:
        t_d, outcome = later[0]
        if outcome == "fallback" and run.result.fault is not None:
            # a controller that is its own fallback latches on the cycle of its runaway
            outcome = "fault" if run.result.fault.t_s - t_d < 0.5 * period else "fallback, then fault"
    else:
        t_d, outcome = t_f, "undetected"
    t_safe = _safe_time(run, spec, period) if outcome in ("fault", "fallback, then fault") else None
    t_0 = t_safe if t_safe is not None else t_d
    window = (t >= t_0) & (t <= t_0 + WINDOW_S)
    if not window.any():
        window = t >= t_0
    xs, rs = x[window], r[window]
    if t_safe is not None and xs.size:
        excursion = float(np.max(np.abs(xs - xs[0])))
    elif xs.size:   # beyond the span of where the nozzle was and where it was asked to be
        lo_m, hi_m = min(xs[0], rs.min()), max(xs[0], rs.max())
        excursion = float(max(lo_m - xs.min(), xs.max() - hi_m, 0.0))
    else:
        excursion = math.nan
    out["tracking_error_mm"] = float(np.max(np.abs(rs - xs))) * 1e3 if xs.size else None
    out["safe_ms"] = (t_safe - t_f) * 1e3 if t_safe is not None else None
    after = x[t >= t_f]
    out.update(outcome=outcome, detected=outcome != "undetected",
               latency_ms=(t_d - t_f) * 1e3 if outcome != "undetected" else None,
               within_bound=outcome != "undetected" and t_d - t_f <= bound + 1e-9,
               excursion_mm=excursion * 1e3, window_s=float(t[window][-1] - t_0) if xs.size else 0.0,
               soft_zone=bool(after.size and (after.min() < lo or after.max() > hi)),
               end_stop=bool(after.size and (after.min() <= 0.0 or after.max() >= config.plant.stroke_m)))
    return out
