"""A CSV profile of (time, position) knots: its reader, and the reference through the prefilter."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from rtctl.reference.base import Reference, RefSample
from rtctl.reference.prefilter import FourthOrderPrefilter
from rtctl.core.schema import ConfigError, read_input_file
from rtctl.core.units import MM


_CSV_POSITION_UNITS = {"position_mm": MM, "position_m": 1.0}


class _RowError(ValueError):
    """A bad row; the caller adds the file and line."""


def read_profile_csv(path: Path) -> tuple[list[float], list[float]]:
    """Rows (time_s, position in the header's unit) -> (times s, positions m)."""
    times: list[float] = []
    pos: list[float] = []
    scale = None
    lineno = 0
    try:
        text = read_input_file(path)   # a regular file of bounded size, or one line why not
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        for row in reader:
            lineno = reader.line_num
            cells = [c.strip() for c in row]
            if not any(cells) or cells[0].startswith("#"):
                continue
            if scale is None:
                if (len(cells) != 2 or cells[0] != "time_s"
                        or cells[1] not in _CSV_POSITION_UNITS):
                    raise _RowError(f"header must be 'time_s,position_mm' (or position_m), "
                                    f"got {','.join(cells)[:60]!r}")
                scale = _CSV_POSITION_UNITS[cells[1]]
                continue
            if len(cells) != 2:
                raise _RowError(f"expected 2 columns, got {len(cells)}")
            try:
                t, x = float(cells[0]), float(cells[1]) * scale
            except ValueError:
                raise _RowError(f"not a number: {','.join(cells)[:60]!r}") from None
            if not (math.isfinite(t) and math.isfinite(x)):
                raise _RowError("non-finite value")
            if times and t <= times[-1]:
                raise _RowError(f"time {t} s is not after the previous {times[-1]} s")
            times.append(t)
            pos.append(x)
    except _RowError as exc:
        raise ValueError(f"{path}:{lineno}: {exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:  # raised while reading the next line
        raise ValueError(f"{path}:{lineno + 1}: unreadable line ({type(exc).__name__})") from None
    if scale is None:
        raise ValueError(f"{path}:1: empty file, expected a 'time_s,position_mm' header")
    if len(times) < 2:
        raise ValueError(f"{path}:{lineno}: need at least 2 data rows, got {len(times)}")
    return times, pos


class CsvProfile(Reference):
    """A CSV of (time_s, position_mm) knots, linearly interpolated, through the exact prefilter.

    The prefilter omega^4/(s+omega)^4 starts at rest at the first knot at
    t0_s + first time and is advanced sequentially on the dt_s grid, its input
    linear within each period, so the derivatives are exact derivatives of the
    position tracked. Before the first knot the input is the first position,
    after the last the last one. The filtered reference lags the knots by about
    4/omega on ramps.
    """

    def __init__(self, path: str | Path, omega_rad_s: float, dt_s: float,
                 t0_s: float = 0.0) -> None:
        self.path = Path(path)
        times, pos = read_profile_csv(self.path)
        self.times_s = tuple(t0_s + t for t in times)
        self.positions_m = tuple(pos)
        self.omega_rad_s, self.dt_s = omega_rad_s, dt_s
        self._f = FourthOrderPrefilter(omega_rad_s, dt_s)
        self._periods_done = 0
        self._segment = 0
        self.reset()

    @property
    def end_time_s(self) -> float:
        """Time of the last knot (the filter still settles for some 10/omega after it)."""
        return self.times_s[-1]

    def reset(self) -> None:
        self._f.rest_at(self.positions_m[0])
        self._periods_done = 0
        self._segment = 0

    def _input(self, t_s: float) -> float:
        """Linear interpolation of the knots; sequential calls walk the segment index forward."""
        times, pos = self.times_s, self.positions_m
        if t_s <= times[0]:
            return pos[0]
        if t_s >= times[-1]:
            return pos[-1]
        seg = self._segment
        while t_s >= times[seg + 1]:
            seg += 1
        self._segment = seg
        return pos[seg] + (pos[seg + 1] - pos[seg]) * (t_s - times[seg]) / (times[seg + 1] - times[seg])

    def sample(self, t_s: float, out: RefSample) -> None:
        t_first, dt = self.times_s[0], self.dt_s
        period = math.floor((t_s - t_first) / dt + 0.5)
        if period < self._periods_done:
            self.reset()
        f = self._f
        if self._periods_done < period:
            r0 = self._input(t_first + self._periods_done * dt)
            while self._periods_done < period:
                self._periods_done += 1
                r1 = self._input(t_first + self._periods_done * dt)
                f.step(r0, (r1 - r0) / dt, dt)
                r0 = r1
        f.fill(out)
