"""Identification speed: wall time of one `rtctl identify` fit beside one simulation of the same log.

The log is the `identify` scenario under PID on the documented plant (24 s at 1 kHz). The
baselines, measured in the same run: the plant alone (`Plant.step`) driven by the logged
current over the whole log, and one evaluation of the fit's model (the plant's kernel on every
segment, for the point and its finite-difference neighbours). Target: a fit in 3 s or less.
Run: python -m benchmarks.identify
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from rtctl.config import Config, default_config_path, load_config
from rtctl.hil.plant.hydraulics import Plant
from rtctl.studies.identification.fit import SEGMENT_S, _parameters, _Problem, held_spread, identify
from rtctl.studies.identification.segments import cut_segments
from rtctl.studies.identification.study import run_log
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil

TARGET_FIT_S = 3.0


def _plant_over_log(config: Config, u: np.ndarray, x0_m: float) -> float:
    plant = Plant(config.plant, x0_m)
    period = config.loop.period_s
    start = time.perf_counter()
    for i in u.tolist():
        plant.step(i, 0.0, period)
    return time.perf_counter() - start


def bench_identify(repeats: int = 3, config: Config | None = None) -> dict[str, Any]:
    """Median wall seconds of a fit, of the plant over the log, and of one model evaluation."""
    config = config or load_config(default_config_path())
    sc = load_scenario("identify", config.plant.stroke_m)
    log = run_log(run_hil(config, sc, "pid"), "identify")
    spread = held_spread(config.model, config.uncertainty)
    fits, evals = [], []
    for _ in range(repeats):
        res = identify(log, config.model, resolution_m=config.encoder.resolution_m, spread=spread)
        fits.append(res.wall_s)
        evals.append(res.evaluations)
    plant_s = statistics.median(_plant_over_log(config, log.u_a, sc.initial_position_m) for _ in range(repeats))
    problem = _Problem(log, cut_segments(log, SEGMENT_S, config.plant.stroke_m), config.model,
                       _parameters(config.model), config.encoder.resolution_m)
    theta = np.array([res.prior[p.key] for p in problem.params] + [0.5])
    batch = []
    for _ in range(repeats):
        problem._point = problem._with_jacobian = None
        start = time.perf_counter()
        problem.evaluate(theta)
        batch.append(time.perf_counter() - start)
    fit_s = statistics.median(fits)
    return {"log_seconds": log.duration_s, "repeats": repeats, "fit_wall_s": fit_s,
            "fit_model_evaluations": statistics.median(evals),
            "plant_step_over_log_wall_s": plant_s,
            "model_evaluation_wall_s": statistics.median(batch),
            "segments": problem.seg.count, "candidates_per_evaluation": len(problem.params) + 1,
            "ratio_fit_to_plant_over_log": fit_s / plant_s,
            "target_fit_s": TARGET_FIT_S, "meets_target": fit_s <= TARGET_FIT_S}


if __name__ == "__main__":
    import json

    print(json.dumps(bench_identify(), indent=2))
