"""Validation of an identified model on another log: simulations from the measured position only.

Longer than the fit's segments (`VALIDATION_SEGMENT_S`), each started at the measured position
with the spool from the current history (`simulate.simulate_segments`); nothing is fitted to
this log, so its NRMSE fit % shows what the model predicts.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rtctl.core.params import HydraulicParams
from rtctl.studies.identification.log import IdentLog
from rtctl.studies.identification.segments import cut_segments, fit_substeps, predict
from rtctl.studies.identification.simulate import simulate_segments

VALIDATION_SEGMENT_S = 0.5      # validation simulations: longer, from the measured position only


def nrmse_fit_percent(error: np.ndarray, y: np.ndarray, w: np.ndarray) -> float:
    """NRMSE fit % of a prediction's `error` over the rows where `w`, against each
    segment's own mean of `y` as the naive predictor."""
    y0 = np.where(w, y, 0.0)
    ref = np.where(w, y0 - y0.sum(axis=-1, keepdims=True) / w.sum(axis=-1, keepdims=True), 0.0)
    return float(100.0 * (1.0 - np.linalg.norm(np.where(w, error, 0.0)) / np.linalg.norm(ref)))


def validate(log: IdentLog, params: HydraulicParams, delay: float, stroke_m: float,
             resolution_m: float) -> dict[str, Any]:
    """Fit % of `VALIDATION_SEGMENT_S` simulations on another log, each started at the
    measured position only (nothing is fitted to this log)."""
    seg = cut_segments(log, VALIDATION_SEGMENT_S, stroke_m)
    if seg.count == 0:
        raise ValueError(f"{log.source}: no {VALIDATION_SEGMENT_S:g} s stretch of usable cycles to validate on")
    d = max(0, int(round(delay)))
    x0 = log.y_m[np.minimum(seg.starts + d, len(log.y_m) - 1)]
    sims = simulate_segments([params], log.u_a, seg.starts, seg.length + seg.pad, x0, log.period_s,
                             fit_substeps(params, log.period_s))
    pred, _ = predict(sims, delay, seg.pad, seg.length)
    rows = seg.starts[:, None] + seg.pad + np.arange(seg.length)[None, :]
    y = log.y_m[rows]
    err = pred[0] - y
    w = log.compared[rows]
    return {"log": log.source, "fit_percent": nrmse_fit_percent(err, y, w), "segments": seg.count,
            "segment_s": VALIDATION_SEGMENT_S, "rms_error_um": float(np.sqrt(np.mean(err[w] ** 2)) * 1e6),
            "max_error_um": float(np.max(np.abs(err[w])) * 1e6),
            "trace": {"t_s": log.t_s[rows].ravel(), "error_m": err.ravel(), "measured_m": y.ravel(),
                      "simulated_m": pred[0].ravel(), "segment_length": seg.length}}
