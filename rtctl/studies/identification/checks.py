"""What `rtctl identify` will not fit, or not write (README, "System identification").

Before the fit: a log taken with a disturbance force (the model has none: the force would be
fitted as bias, leakage and spring) is refused when its logged force exceeds
F_max = resolution Ap^2 / (Ctl_hi T_seg), the force whose leakage drift moves the piston by one
encoder count over one fit segment (Ctl_hi: the set's highest leakage; 25 N on the test bed).
A rig's own log has no force column (it cannot be measured): the checks after the fit catch
what such a log does to the fit.

After the fit, refused (nothing written): a strictly positive quantity (valve flow, spool lag)
whose standard error is as large as the value (the log does not excite it), and a delay below
-0.5 periods (it rounds to a negative delay: not causal). Flagged, and the base config's range
kept: a parameter whose narrowed +-3 se range is wider than the uncertainty set's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.studies.identification.fit import DELAY_KEY, SEGMENT_S, FitResult

FORCE_COLUMN = "force_n"
POSITIVE = ("rated_flow_l_min", "spool_time_constant_ms")
MIN_DELAY_PERIODS = -0.5


def force_limit_n(model, uncertainty, resolution_m: float) -> float:
    """F_max = resolution Ap^2 / (Ctl_hi T_seg) (inf when the set has no leakage at all)."""
    from rtctl.runtime.bounds import set_edges

    _, ctl_hi = set_edges(uncertainty, "leakage_m5_per_n_s", model.leakage_m5_per_n_s, 1.0)
    if ctl_hi <= 0.0:
        return float("inf")
    return resolution_m * model.piston_area_m2 ** 2 / (ctl_hi * SEGMENT_S)


def logged_force_n(path: str | Path) -> np.ndarray | None:
    """The log's force column (N) where it has one (a simulated run's), else None."""
    header_at, header = None, []
    with open(path, encoding="utf-8") as fh:
        for i, line in enumerate(fh):
            if line.strip() and not line.lstrip().startswith("#"):
                header_at, header = i, [c.strip() for c in line.split(",")]
                break
    if header_at is None or FORCE_COLUMN not in header:
        return None
    try:   # read_log has read the file whole already: an unreadable one was refused there
        col = np.loadtxt(path, delimiter=",", comments="#", skiprows=header_at + 1,
                         usecols=[header.index(FORCE_COLUMN)], ndmin=1)
    except ValueError:
        return None
    col = col[np.isfinite(col)]
    return col if col.size else None


def check_force(path: str | Path, limit_n: float) -> None:
    """ValueError (one line) when the log was taken with a disturbance force above `limit_n`."""
    force = logged_force_n(path)
    if force is not None and np.max(np.abs(force)) > limit_n:
        raise ValueError(f"{path}: logged with a disturbance force up to {np.max(np.abs(force)):.0f} N (the fit "
                         f"allows {limit_n:.0f} N: its model has no disturbance); log with the water flow off "
                         f"(scenario identify, and validate for --validate)")


def refusals(result: FitResult) -> list[str]:
    """Why the fitted model must not be written (empty: it may)."""
    out = []
    for k in POSITIVE:
        if k in result.values and result.total_se(k) >= abs(result.values[k]):
            out.append(f"{k} = {result.values[k]:.3g} +- {result.total_se(k):.2g}: the standard error is as "
                       f"large as the value (the log does not excite it: weak or disturbed excitation)")
    if DELAY_KEY in result.values and result.values[DELAY_KEY] < MIN_DELAY_PERIODS:
        out.append(f"{DELAY_KEY} = {result.values[DELAY_KEY]:.2f} +- {result.total_se(DELAY_KEY):.2g} periods: "
                   f"negative (a reading before the current that caused it): not causal")
    return out


def wider_than_prior(result: FitResult, uncertainty, narrow_sigmas: float) -> dict[str, str]:
    """The parameters whose narrowed range (+- narrow_sigmas se) is wider than the set's: why."""
    out = {}
    for r in uncertainty.ranges:
        if r.name not in result.values:
            continue
        width = 2.0 * narrow_sigmas * result.total_se(r.name)
        nominal = result.prior.get(r.name, 1.0)
        prior = (r.high - r.low) * (abs(nominal) if r.kind == "factor" else 1.0)
        if width >= prior:
            out[r.name] = (f"+-{narrow_sigmas:g} se = {width:.3g} wide, the set's {prior:.3g}: "
                           "not narrowed (the base range kept)")
    return out
