"""Reading a per-cycle CSV log for identification, and the checks that make it usable.

Columns are selected by name (the headers `rtctl.telemetry.records` writes, in engineering units);
lines starting with `#` are metadata and skipped wherever they are. Every problem is a
`LogError` with one line naming the file and what is wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.telemetry.records import engineering_name
from rtctl.core.text import exception_line
from rtctl.core.units import MA, MM

# SI column -> what the fit uses it for
TIME, POSITION, CURRENT = "t_s", "y_meas_m", "u_a"
STATE = "state_id"           # daemon logs only: the supervisor's state per cycle
REQUIRED = (TIME, POSITION, CURRENT)
LATENCY = "latency_s"        # daemon logs only: the cycle's wake-up latency (its read was that late)
DEVICE_TIME = "t_device_s"   # daemon logs only: the device's time of the sample the cycle read

# A daemon that overran skipped its missed periods; the device held the last current through
# them, so a fit runs on through a gap of up to this many periods (longer: the log breaks).
MAX_HELD_PERIODS = 20
# A position read later than this share of a period after the cycle's deadline may be the
# device's next sample: it is not compared (its current is still used).
LATE_READ_SHARE = 0.25
# A read that found no new sample (the device time did not advance) is not compared. After
# more reads than this in a row without one, the device fell behind or the link lost frames,
# and whether the device applied each command of that stretch in its period is not known:
# those rows and the first sample after them break the log.
MAX_STALE_READS = 1


MAX_LOG_BYTES = 256 << 20
"""The largest log read (checked by size before a byte is read): 256 MiB is ~1.7 M rows of a
daemon log at ~160 bytes a row, 28 min at 1 kHz, more than any identification run needs (the
shipped `identify` scenario lasts a minute); the fit holds ~3x the file in memory (the lines,
then the table), so this keeps it under 1 GB."""
MAX_LINE_BYTES = 64 << 10
"""A row is ~160 bytes (a metadata line a few hundred): a "line" longer than this is not a log
of rtctl's (a sparse file of zeros has no newline at all) and is refused as it is read."""


class LogError(ValueError):
    """The log cannot be used for identification (one line, exit 2)."""


@dataclass(frozen=True)
class IdentLog:
    """The samples a fit uses (SI), one per loop period: y[k] read at the start of cycle k,
    u[k] applied over the period that follows. `valid[k]`: the current over period k is
    known (a simulation may run through it); `measured[k]`: y[k] is a new sample read on
    time, to compare with the simulation (None: wherever valid)."""

    source: str
    period_s: float
    t_s: np.ndarray
    y_m: np.ndarray
    u_a: np.ndarray
    valid: np.ndarray
    measured: np.ndarray | None = None

    @property
    def compared(self) -> np.ndarray:
        """The rows whose position a fit compares."""
        return self.valid if self.measured is None else self.valid & self.measured

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) > 1 else 0.0


def _read_table(path: Path) -> tuple[list[str], np.ndarray]:
    try:
        fh = open(path, encoding="utf-8")
    except FileNotFoundError:
        raise LogError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a directory, not a CSV log") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size > MAX_LOG_BYTES:
            raise LogError(f"{path}: {size} bytes, larger than the {MAX_LOG_BYTES >> 20} MiB a log may be")
        try:
            header: list[str] | None = None
            lines = []
            for line in iter(lambda: fh.readline(MAX_LINE_BYTES + 1), ""):
                if len(line) > MAX_LINE_BYTES:
                    raise LogError(f"{path}: a line longer than {MAX_LINE_BYTES} characters: not a CSV log")
                s = line.strip()
                if not s or s.startswith("#"):
                    continue
                if header is None:
                    header = [c.strip() for c in s.split(",")]
                else:
                    lines.append(s)
        except UnicodeDecodeError:
            raise LogError(f"{path}: not a text CSV log") from None
    if header is None:
        raise LogError(f"{path}: empty log, expected a header line")
    if not lines:
        return header, np.empty((0, len(header)))
    try:
        data = np.loadtxt(lines, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise LogError(f"{path}: unreadable row: {exception_line(exc)}") from None
    if data.shape[1] != len(header):
        raise LogError(f"{path}: {data.shape[1]} values per row, but the header names {len(header)}")
    return header, data


def read_log(path: str | Path, period_s: float, *, running_state: int | None = None) -> IdentLog:
    """The log at `path`, checked against the config's loop period `period_s`.

    `running_state`: the daemon's state code in which the controller drives the valve; rows
    of a daemon log in any other state are not used.
    """
    p = Path(path)
    header, data = _read_table(p)
    cols = {}
    for name in REQUIRED + (STATE,):
        csv_name, scale = engineering_name(name)
        if csv_name in header:
            cols[name] = data[:, header.index(csv_name)] * (1.0 / scale)
        elif name in REQUIRED:
            raise LogError(f"{p}: no column {csv_name!r} (has: {', '.join(header)}); "
                           "expected a log of rtctl hil --log or rtctl run --log")
    t, y, u = cols[TIME], cols[POSITION], cols[CURRENT]
    if len(t) < 3:
        raise LogError(f"{p}: too short: {len(t)} rows")
    dt = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(dt <= 0.0):
        raise LogError(f"{p}: the {engineering_name(TIME)[0]} column is not strictly increasing")
    step = float(np.median(dt))
    if abs(step - period_s) > 0.01 * period_s:
        raise LogError(f"{p}: logged at {1.0 / step:.6g} Hz, but the config's loop.rate_hz is "
                       f"{1.0 / period_s:.6g} Hz (give the config the run used: --config)")
    valid = np.isfinite(y) & np.isfinite(u)
    if running_state is not None and STATE in cols:
        valid &= cols[STATE] == running_state
    measured = np.ones(len(t), dtype=bool)
    if LATENCY in header:
        latency = data[:, header.index(LATENCY)]
        measured = ~(latency > LATE_READ_SHARE * period_s)   # NaN (no timing) counts as on time
    if DEVICE_TIME in header:
        fresh, outage = _fresh_samples(data[:, header.index(DEVICE_TIME)])
        measured &= fresh
        valid &= ~outage
    t, y, u, valid, measured = _on_the_period_grid(t, y, u, valid, measured, period_s)
    return IdentLog(str(p), period_s, t, y, u, valid, measured)


def _fresh_samples(t_device: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(fresh, outage) per row: fresh, the row read a sample newer than the row before (no
    device time: counted as fresh); outage, the row is in or ends a stretch of more than
    MAX_STALE_READS reads without a new sample."""
    prev = np.concatenate(([np.nan], t_device[:-1]))
    fresh = ~(t_device <= prev)          # NaN on either side compares False: fresh
    stale = ~fresh
    starts = stale & np.concatenate(([True], fresh[:-1]))
    stretch = np.where(stale, np.cumsum(starts), 0)      # 1, 2, ... per stale stretch; 0 fresh
    length = np.bincount(stretch)
    long_stale = stale & (length[stretch] > MAX_STALE_READS)
    outage = long_stale.copy()
    outage[1:] |= long_stale[:-1]          # and the fresh row that ends it
    return fresh, outage


def _on_the_period_grid(t: np.ndarray, y: np.ndarray, u: np.ndarray, valid: np.ndarray,
                        measured: np.ndarray, period_s: float) -> tuple[np.ndarray, ...]:
    """One row per period: the periods a daemon skipped (an overrun) are put back, with the
    current it had written held and no position; a row off the period grid, or after a gap
    longer than MAX_HELD_PERIODS (nothing is put back there), breaks the log (that row and
    its neighbours are not valid)."""
    slots = np.round((t - t[0]) / period_s)
    off_grid = np.abs((t - t[0]) - slots * period_s) > 0.05 * period_s
    gap = np.clip(np.nan_to_num(np.diff(slots)), 0, MAX_HELD_PERIODS + 2).astype(np.int64)   # periods to the next row
    broken = off_grid.copy()
    broken[1:] |= off_grid[:-1] | (gap < 1) | (gap > MAX_HELD_PERIODS + 1)
    valid = valid & ~broken
    valid[:-1] &= ~off_grid[1:]
    fill = np.where(gap <= MAX_HELD_PERIODS + 1, np.maximum(gap - 1, 0), 0)   # rows put back after each
    fill = np.append(fill, 0)
    src = np.repeat(np.arange(len(t)), fill + 1)        # each inserted row copies the row before
    first = np.concatenate(([0], np.cumsum(fill + 1)[:-1]))
    inserted = np.ones(len(src), dtype=bool)
    inserted[first] = False
    offset = np.arange(len(src)) - first[src]        # periods after its source row
    t_g = t[src] + offset * period_s
    y_g = np.where(inserted, np.nan, y[src])
    return t_g, y_g, u[src], valid[src], measured[src] & valid[src] & ~inserted


def check_excitation(log: IdentLog, *, resolution_m: float, current_limit_a: float,
                     min_duration_s: float) -> None:
    """Refuse logs that cannot identify anything: too short, unexcited, or saturated."""
    v = log.valid
    n = int(v.sum())
    if n * log.period_s < min_duration_s:
        raise LogError(f"{log.source}: too short: {n * log.period_s:.3g} s of usable cycles, "
                       f"need at least {min_duration_s:g} s")
    over = np.abs(log.u_a) > 1.001 * current_limit_a    # the loop never applies more; 0.1 %: the log's rounding
    if over.any():
        k = int(np.argmax(over))
        raise LogError(f"{log.source}: {int(over.sum())} rows with a current beyond the limit "
                       f"{current_limit_a / MA:g} mA (the first at t = {log.t_s[k]:g} s: "
                       f"{log.u_a[k] / MA:.4g} mA); not a log of this config's valve")
    u, y = log.u_a[v], log.y_m[log.compared]
    saturated = np.abs(u) >= 0.99 * current_limit_a
    if float(saturated.mean()) > 0.5:
        raise LogError(f"{log.source}: current saturated at the limit in {100 * saturated.mean():.0f} % "
                       "of the cycles: the valve's response is not seen")
    if float(np.std(u)) < 0.005 * current_limit_a or float(np.ptp(y)) < 10.0 * resolution_m:
        raise LogError(f"{log.source}: no excitation: current std {np.std(u) / MA:.3g} mA, position range "
                       f"{np.ptp(y) / MM:.3g} mm (run the identify scenario: --scenario identify)")
