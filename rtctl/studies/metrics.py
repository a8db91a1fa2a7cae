"""Performance metrics of a run (docs/model.md section 5): the one place they are defined.

Inputs are numpy arrays in SI (s, m, A). Threshold crossing times are
interpolated linearly between samples. `report` converts to engineering units
with the unit in the key, NaN becoming None so the result is JSON-safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from rtctl.core.units import MA, MM

# A sample this close to the step time counts as "from the step on" (float noise).
_T_EPS_S = 1e-9


@dataclass(frozen=True, slots=True)
class StepMetrics:
    """Step-response figures, SI. Times are measured from the step; NaN when undefined."""

    rise_time_s: float            # 0-100 %: first y_n >= 1 within one encoder count (paper)
    rise_time_10_90_s: float      # first 90 % crossing minus first 10 % crossing
    time_to_98_s: float           # first y_n >= 0.98
    settling_time_s: float        # last entry into the +-band around the target
    overshoot_m: float            # >= 0, beyond the target in the step's direction
    steady_state_error_m: float   # |target - mean(y over the final window)|
    iae_m_s: float                # integral |r - y| dt from the step on
    ise_m2_s: float               # integral (r - y)^2 dt
    itae_m_s2: float              # integral (t - t_step) |r - y| dt
    max_abs_error_m: float        # max |r - y| from the step on
    max_current_a: float          # max |u|
    sum_abs_du_a: float           # sum |u[k] - u[k-1]|: chattering index


@dataclass(frozen=True, slots=True)
class TrackingMetrics:
    """Tracking figures over a window, SI."""

    max_abs_error_m: float
    rms_error_m: float            # sqrt(ISE / window length)
    iae_m_s: float
    ise_m2_s: float
    max_current_a: float
    sum_abs_du_a: float


def _as_arrays(t_s, *signals) -> list[np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("metrics: t_s must be a 1-D array of at least 2 samples")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("metrics: t_s must be strictly increasing")
    out = [t]
    for s in signals:
        a = np.asarray(s, dtype=float)
        if a.shape != t.shape:
            raise ValueError(f"metrics: signal of shape {a.shape} does not match t_s {t.shape}")
        out.append(a)
    return out


def _window(t: np.ndarray, t_from_s: float) -> np.ndarray:
    sel = t >= t_from_s - _T_EPS_S
    if np.count_nonzero(sel) < 2:
        raise ValueError(f"metrics: fewer than 2 samples at or after t = {t_from_s} s")
    return sel


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _first_crossing(t: np.ndarray, yn: np.ndarray, level: float) -> float:
    """First time `yn >= level`, interpolated between samples; NaN if never."""
    idx = np.flatnonzero(yn >= level)
    if idx.size == 0:
        return math.nan
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    y0, y1 = yn[k - 1], yn[k]
    return float(t[k - 1] + (level - y0) / (y1 - y0) * (t[k] - t[k - 1]))


def _settling_time(t: np.ndarray, yn: np.ndarray, band: float) -> float:
    """Time of the last entry into |yn - 1| <= band; NaN if the record ends outside."""
    dev = np.abs(yn - 1.0)
    outside = np.flatnonzero(dev > band)
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if k == t.size - 1:
        return math.nan
    d0, d1 = dev[k], dev[k + 1]
    return float(t[k] + (d0 - band) / (d0 - d1) * (t[k + 1] - t[k]))


def _effort(u: np.ndarray) -> tuple[float, float]:
    return float(np.max(np.abs(u))), float(np.sum(np.abs(np.diff(u))))


def step_metrics(t_s, y_m, r_m, u_a, *, t_step_s: float, y0_m: float, target_m: float,
                 resolution_m: float, band: float = 0.02,
                 final_window_s: float = 0.5) -> StepMetrics:
    """Step-response metrics of a step from `y0_m` to `target_m` at `t_step_s`.

    `r_m` is the reference actually tracked (possibly prefiltered): the error
    integrals use r - y. The normalised response y_n = (y - y0)/(target - y0)
    gives the rise, settling and overshoot figures. `band` is a fraction of the
    step size; `final_window_s` is the tail over which the steady state is averaged.
    """
    t, y, r, u = _as_arrays(t_s, y_m, r_m, u_a)
    step = target_m - y0_m
    if step == 0.0:
        raise ValueError("metrics: target_m equals y0_m, the step is empty")
    if resolution_m < 0.0 or not 0.0 < band < 1.0 or final_window_s <= 0.0:
        raise ValueError("metrics: need resolution_m >= 0, 0 < band < 1, final_window_s > 0")
    sel = _window(t, t_step_s)
    tw = t[sel] - t_step_s
    yw, rw, uw = y[sel], r[sel], u[sel]
    yn = (yw - y0_m) / step

    t10 = _first_crossing(tw, yn, 0.1)
    t90 = _first_crossing(tw, yn, 0.9)
    e = rw - yw
    ae = np.abs(e)
    tail = yw[tw >= tw[-1] - final_window_s]
    max_u, sum_du = _effort(uw)
    return StepMetrics(
        rise_time_s=_first_crossing(tw, yn, 1.0 - resolution_m / abs(step)),
        rise_time_10_90_s=t90 - t10,
        time_to_98_s=_first_crossing(tw, yn, 0.98),
        settling_time_s=_settling_time(tw, yn, band),
        overshoot_m=max(0.0, float(np.max(yn)) - 1.0) * abs(step),
        steady_state_error_m=abs(target_m - float(np.mean(tail))),
        iae_m_s=_trapz(ae, tw),
        ise_m2_s=_trapz(e * e, tw),
        itae_m_s2=_trapz(tw * ae, tw),
        max_abs_error_m=float(np.max(ae)),
        max_current_a=max_u,
        sum_abs_du_a=sum_du,
    )


def tracking_metrics(t_s, y_m, r_m, u_a, *, t_from_s: float = 0.0) -> TrackingMetrics:
    """Tracking metrics of e = r - y over the samples from `t_from_s` on."""
    t, y, r, u = _as_arrays(t_s, y_m, r_m, u_a)
    sel = _window(t, t_from_s)
    tw, e = t[sel], r[sel] - y[sel]
    ise = _trapz(e * e, tw)
    max_u, sum_du = _effort(u[sel])
    return TrackingMetrics(
        max_abs_error_m=float(np.max(np.abs(e))),
        rms_error_m=math.sqrt(ise / (tw[-1] - tw[0])),
        iae_m_s=_trapz(np.abs(e), tw),
        ise_m2_s=ise,
        max_current_a=max_u,
        sum_abs_du_a=sum_du,
    )


# "Settled": a step response is settled when |target - y| stays within this band over the whole
# final window. The band is SETTLE_COUNTS encoder counts (the reading is whole counts: half a
# count of quantisation, plus a count or two of noise and dither while holding) plus
# SETTLE_FRACTION of the step (0.2 %: 0.075 mm of the 37.5 mm step, a quarter of the paper's
# best steady-state error). A response still decaying (the PID's overshoot) or cycling
# (a limit cycle of a few counts or more) is not settled, and its mean is no steady state.
SETTLE_COUNTS = 3.0
SETTLE_FRACTION = 0.002


def settle_band_m(resolution_m: float, step_m: float) -> float:
    """The settled band of a step of `step_m` read by an encoder of `resolution_m`."""
    return SETTLE_COUNTS * resolution_m + SETTLE_FRACTION * abs(step_m)


@dataclass(frozen=True, slots=True)
class FinalWindowMetrics:
    """Figures that catch what the averages hide, SI: a limit cycle in the final window, a
    response that has not settled, a controller that lives at the current limit, and (for a
    step) the reference's own rise time, the floor of any controller's."""

    final_rms_error_m: float        # RMS of r - y over the final window
    final_p2p_error_m: float        # max - min of r - y over the final window
    current_limit_fraction: float   # fraction of the evaluated cycles with |u| at the current limit
    settled: bool | None            # step: |target - y| <= settle_band over the final window; else None
    settle_band_m: float            # NaN when not a step
    reference_rise_time_s: float    # step: the reference's 0-100 % rise time (same rule as rise_time_s)


def final_window_metrics(t_s, y_m, r_m, u_a, *, t_from_s: float, final_window_s: float,
                         current_limit_a: float | None, resolution_m: float,
                         y0_m: float | None = None, target_m: float | None = None) -> FinalWindowMetrics:
    """The final-window figures of a run evaluated from `t_from_s`; `y0_m`, `target_m` for a step.

    A cycle is at the current limit when |u| is within 0.1 % of `current_limit_a` (the
    limiter clips to it exactly; the margin takes float rounding of the engineering units);
    without a limit the fraction is NaN.
    """
    t, y, r, u = _as_arrays(t_s, y_m, r_m, u_a)
    if final_window_s <= 0.0 or resolution_m < 0.0 or (current_limit_a is not None
                                                        and not current_limit_a > 0.0):
        raise ValueError("metrics: need final_window_s > 0, current_limit_a > 0, resolution_m >= 0")
    sel = _window(t, t_from_s)
    tw, yw, rw, uw = t[sel], y[sel], r[sel], u[sel]
    tail = tw >= tw[-1] - final_window_s - _T_EPS_S
    e = rw[tail] - yw[tail]
    at_limit = (math.nan if current_limit_a is None
                else float(np.mean(np.abs(uw) >= current_limit_a * (1.0 - 1e-3))))
    settled: bool | None = None
    band = ref_rise = math.nan
    if target_m is not None and y0_m is not None:
        step = target_m - y0_m
        if step == 0.0:
            raise ValueError("metrics: target_m equals y0_m, the step is empty")
        band = settle_band_m(resolution_m, step)
        settled = bool(np.max(np.abs(target_m - yw[tail])) <= band)
        rn = (rw - y0_m) / step
        ref_rise = _first_crossing(tw - t_from_s, rn, 1.0 - resolution_m / abs(step))
    return FinalWindowMetrics(
        final_rms_error_m=float(np.sqrt(np.mean(e * e))),
        final_p2p_error_m=float(np.max(e) - np.min(e)),
        current_limit_fraction=at_limit,
        settled=settled,
        settle_band_m=band,
        reference_rise_time_s=ref_rise,
    )


_PER_MM = 1.0 / MM     # m -> mm (exactly 1000.0)
_PER_MA = 1.0 / MA     # A -> mA

# SI field name -> (report key, factor to the engineering unit).
_REPORT_UNITS: dict[str, tuple[str, float]] = {
    "rise_time_s": ("rise_time_s", 1.0),
    "rise_time_10_90_s": ("rise_time_10_90_s", 1.0),
    "time_to_98_s": ("time_to_98_s", 1.0),
    "settling_time_s": ("settling_time_s", 1.0),
    "overshoot_m": ("overshoot_mm", _PER_MM),
    "steady_state_error_m": ("steady_state_error_mm", _PER_MM),
    "max_abs_error_m": ("max_abs_error_mm", _PER_MM),
    "rms_error_m": ("rms_error_mm", _PER_MM),
    "iae_m_s": ("iae_mm_s", _PER_MM),
    "ise_m2_s": ("ise_mm2_s", _PER_MM ** 2),
    "itae_m_s2": ("itae_mm_s2", _PER_MM),
    "max_current_a": ("max_current_ma", _PER_MA),
    "sum_abs_du_a": ("sum_abs_du_ma", _PER_MA),
    "final_rms_error_m": ("final_rms_error_mm", _PER_MM),
    "final_p2p_error_m": ("final_p2p_error_mm", _PER_MM),
    "current_limit_fraction": ("current_limit_fraction", 1.0),
    "settled": ("settled", 1.0),
    "settle_band_m": ("settle_band_mm", _PER_MM),
    "reference_rise_time_s": ("reference_rise_time_s", 1.0),
}


def report(m: StepMetrics | TrackingMetrics | FinalWindowMetrics) -> dict[str, float | bool | None]:
    """Engineering-unit view of a metrics record (unit in each key); NaN -> None, flags as they are."""
    out: dict[str, float | bool | None] = {}
    for f in fields(m):
        key, factor = _REPORT_UNITS[f.name]
        raw = getattr(m, f.name)
        if raw is None or isinstance(raw, bool):
            out[key] = raw
            continue
        v = float(raw)
        out[key] = None if math.isnan(v) else v * factor
    return out


# Report keys (engineering units, mm) shown as "< 1 count" in tables when below one encoder count.
COUNT_KEYS: frozenset[str] = frozenset(key for key, _ in _REPORT_UNITS.values() if key.endswith("_mm"))
BELOW_ONE_COUNT = "< 1 count"
