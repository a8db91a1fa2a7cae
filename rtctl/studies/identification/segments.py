"""The fit's segments of a log: where they start, what they compare, and the delayed prediction.

A segment is a stretch of valid cycles away from the end stops, simulated from its own start
(rtctl/studies/identification/fit.py); `pad` periods before its first compared row leave room
for the transport delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.core.params import HydraulicParams
from rtctl.studies.identification.log import IdentLog

MAX_DELAY = 3                   # periods of transport delay the fit allows
STOP_MARGIN_M = 2e-3            # segments that come this close to an end stop are not used
MIN_COMPARED_SHARE = 0.8        # a segment compares at least this share of its rows' positions
FIT_SUBSTEPS_MIN = 4            # RK4 sub-steps per period in the fit (tests/test_identify_simulate.py)


def fit_substeps(p: HydraulicParams, period_s: float) -> int:
    """RK4 sub-steps per period for the fit: |lambda| h <= 2.5 on the fastest rate (the friction's
    slope at rest or the hydraulic mode; RK4 is stable to 2.78), at least FIT_SUBSTEPS_MIN.
    The fit takes the largest over the candidates it evaluates together."""
    rate = max(p.friction_rate_1_s, p.hydraulic_natural_freq_rad_s)
    return max(FIT_SUBSTEPS_MIN, math.ceil(period_s * rate / 2.5))


@dataclass
class Segments:
    """Start rows of the segments of a log, and the data they cover."""

    starts: np.ndarray
    length: int          # periods compared per segment
    pad: int             # periods simulated before the first compared one (room for the delay)

    @property
    def count(self) -> int:
        return len(self.starts)


def _held(y: np.ndarray) -> np.ndarray:
    """`y` with each NaN replaced by the last finite value before it."""
    idx = np.where(np.isfinite(y), np.arange(len(y)), 0)
    return y[np.maximum.accumulate(idx)]


def cut_segments(log: IdentLog, seconds: float, stroke_m: float, pad: int = MAX_DELAY) -> Segments:
    """Consecutive, non-overlapping segments of valid cycles away from the end stops, their
    first pad + 1 positions measured (the start) and most of the rest."""
    length = max(10, int(round(seconds / log.period_s)))
    span = length + pad + 1
    y = _held(log.y_m)   # a row without a position (a skipped period) is where the last one was
    ok = log.valid & (y > STOP_MARGIN_M) & (y < stroke_m - STOP_MARGIN_M)
    starts = []
    a = 0
    n = len(ok)
    # bad[k] = number of unusable rows before k: a window is clean when the count does not grow
    bad = np.concatenate(([0], np.cumsum(~ok)))
    unseen = np.concatenate(([0], np.cumsum(~log.compared)))
    most = (1.0 - MIN_COMPARED_SHARE) * length
    while a + span <= n:
        if (bad[a + span] - bad[a] == 0 and unseen[a + pad + 1] - unseen[a] == 0
                and unseen[a + span] - unseen[a + pad + 1] <= most):
            starts.append(a)
            a += length   # the compared rows follow on; the next pad overlaps this segment's end
        else:
            a += 1
    return Segments(np.array(starts, dtype=int), length, pad)


def predict(x_sim: np.ndarray, delay: float, pad: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Measured-position prediction (..., length): x_sim at row pad + i - delay, and d/d delay."""
    d0 = int(math.floor(delay))
    frac = delay - d0
    i = pad + np.arange(length) - d0
    hi = x_sim[..., i]
    lo = x_sim[..., i - 1]
    return hi + frac * (lo - hi), lo - hi
