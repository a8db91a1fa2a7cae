"""Per-cycle telemetry: the column set, a preallocated recorder, and the CSV log format.

Columns are named in SI with the unit as suffix (`_m`, `_m_s`, `_a`, ...). The CSV log
is an edge, so it is written in engineering units (mm, mA); `engineering_name` is the
one rule that maps a column to its CSV header and scale. Logs are opened and given their
metadata by rtctl.telemetry.logfile; both `rtctl hil` and `rtctl run` write the columns of
rtctl.telemetry.writer.log_ring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from rtctl.reference import RefSample
from rtctl.core.units import BAR, MA, MM

# Fixed leading columns of every record; controller terms follow.
BASE_COLUMNS: tuple[str, ...] = (
    "t_s",          # cycle time from the start of the run
    "x_ref_m",      # reference position x_d
    "v_ref_m_s",    # reference velocity
    "y_meas_m",     # measured (encoder) position
    "x_true_m",     # true piston position (simulated plant only, else NaN)
    "force_n",      # true disturbance force (simulated plant only, else NaN)
    "u_cmd_a",      # controller output before limits
    "u_a",          # valve current sent
)
N_BASE = len(BASE_COLUMNS)

# SI suffix -> (engineering suffix, scale). Longest suffixes first.
_ENGINEERING: tuple[tuple[str, str, float], ...] = (
    ("_m_s3", "_mm_s3", 1.0 / MM), ("_m_s2", "_mm_s2", 1.0 / MM), ("_m_s", "_mm_s", 1.0 / MM),
    ("_m", "_mm", 1.0 / MM), ("_a", "_ma", 1.0 / MA), ("_pa", "_bar", 1.0 / BAR),
)


def engineering_name(column: str) -> tuple[str, float]:
    """CSV header and scale factor for an SI column name."""
    for si, eng, scale in _ENGINEERING:
        if column.endswith(si):
            return column[: -len(si)] + eng, scale
    return column, 1.0


class ArrayRecorder:
    """Preallocated (capacity x columns) float array; `record` copies one cycle into it."""

    def __init__(self, capacity: int, term_names: Sequence[str]) -> None:
        self.columns: tuple[str, ...] = BASE_COLUMNS + tuple(term_names)
        self.data = np.full((capacity, len(self.columns)), math.nan)
        self.count = 0
        self.dropped = 0
        self._n_terms = len(term_names)

    def record(self, t_s: float, ref: RefSample, y_m: float, x_true_m: float, force_n: float,
               u_cmd_a: float, u_a: float, terms: Sequence[float]) -> None:
        i = self.count
        if i >= self.data.shape[0]:
            self.dropped += 1
            return
        row = self.data[i]
        row[0] = t_s
        row[1] = ref.x_m
        row[2] = ref.v_m_s
        row[3] = y_m
        row[4] = x_true_m
        row[5] = force_n
        row[6] = u_cmd_a
        row[7] = u_a
        if self._n_terms:
            row[N_BASE:] = terms
        self.count = i + 1

    def column(self, name: str) -> np.ndarray:
        """The recorded values of one column (a view)."""
        return self.data[: self.count, self.columns.index(name)]

    def rows(self) -> np.ndarray:
        return self.data[: self.count]


def csv_header(columns: Sequence[str]) -> str:
    return ",".join(engineering_name(c)[0] for c in columns)


def csv_scales(columns: Sequence[str]) -> np.ndarray:
    return np.array([engineering_name(c)[1] for c in columns])


def write_csv_rows(f: IO[str], rows: np.ndarray, scales: np.ndarray) -> None:
    """Append rows (SI) to an open CSV file in engineering units."""
    if len(rows):
        np.savetxt(f, rows * scales, delimiter=",", fmt="%.9g")


def read_csv(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Read a log (engineering units, as written), skipping its `#` metadata lines
    (rtctl.telemetry.logfile; pandas: `pandas.read_csv(path, comment="#")`)."""
    with open(path, encoding="utf-8") as f:
        line = f.readline()
        while line.startswith("#"):
            line = f.readline()
        header = line.strip().split(",")
        data = np.loadtxt(f, delimiter=",", ndmin=2, comments="#")
    return header, data
