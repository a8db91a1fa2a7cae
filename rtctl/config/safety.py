"""The `safety:` section: output limits, the physical inputs of the input checks, runaway bounds.

The input checks' thresholds are not here: rtctl/runtime/bounds.py derives them from the
model, the uncertainty set, the envelope and these inputs (a motion budget, a number of
sigmas of encoder noise, a travel in counts, the DSP's watchdog).
"""

from __future__ import annotations

from dataclasses import dataclass

from rtctl.config.parsed import Parsed, bounded
from rtctl.drivers.wire.protocol import DEVICE_FAULT_BITS as DEVICE_BITS
from rtctl.core.schema import Reader
from rtctl.core.units import MA, MM, MS

__all__ = ["DEVICE_BITS", "SafetyConfig", "parse_safety"]


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """The `safety:` section in SI."""

    current_slew_a_per_s: float
    soft_stroke_min_m: float
    soft_stroke_max_m: float
    blind_budget_m: float          # the drift a blind loop may allow (stale feedback, missed periods)
    noise_sigmas: float            # encoder noise margin, in standard deviations of the set's worst noise
    freeze_travel_counts: int      # guaranteed travel before a reading that does not move is frozen
    device_watchdog_s: float       # the DSP's command watchdog: no blind time is allowed beyond it
    position_margin_m: float
    heartbeat_timeout_s: float
    device_fault_mask: int
    runaway_error_floor_m: float
    runaway_error_lag_s: float
    runaway_error_lag_factor: float
    runaway_error_s: float
    runaway_innovation_m: float
    runaway_innovation_s: float


def _device_fault_mask(r: Reader) -> int:
    names = r.raw("device_fault_bits")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise r.error("device_fault_bits", f"must be a list of names from {', '.join(DEVICE_BITS)}"
                                           f", got {names!r}")
    mask = 0
    for n in names:
        if n not in DEVICE_BITS:
            raise r.error("device_fault_bits", f"unknown fault bit {n!r}; choose from "
                                               f"{', '.join(DEVICE_BITS)}")
        mask |= DEVICE_BITS[n]
    return mask


def parse_safety(r: Reader, parsed: Parsed) -> SafetyConfig:
    """Positions are bounded by the model's stroke."""
    stroke_mm = parsed["model"].stroke_m / MM
    stroke_key = parsed.model_key("stroke_mm")

    def position(key: str, **bounds: float) -> float:
        return bounded(r, key, r.number(key, **bounds), stroke_key, le=stroke_mm) * MM

    slew = r.number("current_slew_ma_per_ms", gt=0.0) * MA / MS
    lo = bounded(r, "soft_stroke_min_mm", r.number("soft_stroke_min_mm", ge=0.0), stroke_key, lt=stroke_mm)
    hi = position("soft_stroke_max_mm", gt=lo)
    budget = r.number("blind_budget_mm", gt=0.0, le=1e6) * MM
    sigmas = r.number("noise_sigmas", ge=0.0, le=100.0)
    travel = r.integer("freeze_travel_counts", ge=1, le=1_000_000)
    watchdog = r.number("device_watchdog_ms", gt=0.0, le=60_000.0) * MS
    pos_margin = position("position_margin_mm", ge=0.0)
    hb_ms = r.number("heartbeat_timeout_ms", gt=0.0, le=60_000.0)
    mask = _device_fault_mask(r)
    floor = position("runaway_error_floor_mm", gt=0.0)
    lag_ms = r.number("runaway_error_lag_ms", ge=0.0, le=60_000.0)
    lag_k = r.number("runaway_error_lag_factor", ge=0.0, le=100.0)
    err_ms = r.number("runaway_error_ms", gt=0.0, le=60_000.0)
    innov = position("runaway_innovation_mm", gt=0.0)
    innov_ms = r.number("runaway_innovation_ms", gt=0.0, le=60_000.0)
    r.done()
    return SafetyConfig(
        current_slew_a_per_s=slew, soft_stroke_min_m=lo * MM, soft_stroke_max_m=hi,
        blind_budget_m=budget, noise_sigmas=sigmas, freeze_travel_counts=travel,
        device_watchdog_s=watchdog, position_margin_m=pos_margin,
        heartbeat_timeout_s=hb_ms * MS, device_fault_mask=mask,
        runaway_error_floor_m=floor, runaway_error_lag_s=lag_ms * MS,
        runaway_error_lag_factor=lag_k, runaway_error_s=err_ms * MS,
        runaway_innovation_m=innov, runaway_innovation_s=innov_ms * MS)
