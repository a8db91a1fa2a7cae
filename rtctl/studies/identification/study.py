"""Identification on hidden plants: the check behind `rtctl identify`'s accuracy claims.

For each plant drawn from the config's uncertainty set (the fit is not told it): run the
`identify` scenario under PID on it, fit, validate on a PID run of the `tracking` reference
with the flow off, then run S/D-Ob on the step and tracking scenarios (with the plant's
water-flow disturbance) once with the shipped nominal model and once with the identified one.
`rtctl identify-study [--samples N] [--seed S]` prints the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from rtctl.config import Config, load_config
from rtctl.core.params import DisturbanceParams
from rtctl.studies.robustness import process_pool
from rtctl.studies.identification.fit import FitResult, held_spread, identify
from rtctl.studies.identification.log import IdentLog
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import HilRun, run_hil
from rtctl.studies.uncertainty import Variant, apply_variant, latin_hypercube
from rtctl.core.units import L_MIN, MA, MS

CONTROLLER = "smc-sdob"


def run_log(run: HilRun, name: str) -> IdentLog:
    """The log of a HIL run as `read_log` would give it from its CSV."""
    rec = run.recorder
    t, y, u = (rec.column(c).copy() for c in ("t_s", "y_meas_m", "u_a"))
    return IdentLog(name, 1.0 / run.rate_hz, t, y, u, np.isfinite(y) & np.isfinite(u))


def identify_plant(config: Config, variant: Variant) -> tuple[FitResult, Config]:
    """Identify the variant's plant from its logs; the config of that rig (hidden plant)."""
    excite = load_scenario("identify", config.plant.stroke_m)
    rig, excite = apply_variant(config, excite, variant)
    tracking = load_scenario("tracking", config.plant.stroke_m)
    tracking = dataclasses.replace(tracking, disturbance=DisturbanceParams())   # flow off
    log = run_log(run_hil(rig, excite, "pid"), f"identify-{variant.index}")
    val = run_log(run_hil(rig, tracking, "pid"), f"tracking-{variant.index}")
    fit = identify(log, config.model, resolution_m=config.encoder.resolution_m, validation=val,
                   spread=held_spread(config.model, config.uncertainty))
    return fit, rig


def evaluate_model(config: Config, variant: Variant, model) -> dict[str, float]:
    """S/D-Ob on the variant's plant (its disturbance too) with `model` as the controllers' model."""
    out = {}
    for name, key in (("step", "steady_state_error_mm"), ("tracking", "max_abs_error_mm")):
        sc = load_scenario(name, config.plant.stroke_m)
        rig, sc = apply_variant(config, sc, variant)
        run = run_hil(dataclasses.replace(rig, model=model), sc, CONTROLLER)
        out[name] = run.metrics[key] if run.result.fault is None else float("inf")
    return out


def plant_row(config: Config, variant: Variant, with_true_model: bool = False) -> dict[str, Any]:
    """One plant: truth, identified values, validation fit, S/D-Ob with both models (and with
    the plant itself as the model: what S/D-Ob's robustness allows at best)."""
    fit, rig = identify_plant(config, variant)
    p = rig.plant
    truth = {"rated_flow_l_min": p.rated_flow_m3_s / L_MIN, "valve_null_bias_ma": p.valve_null_bias_a / MA,
             "spool_time_constant_ms": p.spool_time_constant_s / MS,
             "delay_samples": float(rig.encoder.delay_samples)}
    nominal = evaluate_model(config, variant, config.model)
    identified = evaluate_model(config, variant, fit.params)
    true = evaluate_model(config, variant, rig.plant) if with_true_model else None
    return {"variant": variant.index, "truth": truth, "fit": fit, "values": fit.values, "se": fit.se,
            "flow_error_percent": 100.0 * (fit.values["rated_flow_l_min"] / truth["rated_flow_l_min"] - 1.0),
            "bias_error_ma": fit.values["valve_null_bias_ma"] - truth["valve_null_bias_ma"],
            "tau_error_percent": 100.0 * (fit.values["spool_time_constant_ms"] / truth["spool_time_constant_ms"] - 1.0),
            "validation_fit_percent": fit.validation["fit_percent"] if fit.validation else float("nan"),
            "nominal": nominal, "identified": identified, "true": true}


def _row(job: tuple[str, int, int, int, bool]) -> dict[str, Any]:
    """One plant's row, from what pickles (a worker rebuilds the config and the draw)."""
    config_path, n, seed, index, with_true_model = job
    config = load_config(config_path)
    excite = load_scenario("identify", config.plant.stroke_m)
    return plant_row(config, latin_hypercube(config, excite, n, seed)[index], with_true_model)


def study_rows(config_path: str, n: int, seed: int, *, indices: Sequence[int] | None = None,
               workers: int = 1, with_true_model: bool = False) -> Iterator[dict[str, Any]]:
    """The rows of plants `indices` (default all n) of the draw (n, seed), in order; with
    `workers` > 1 on a process pool (each plant takes ~20-30 s of one core)."""
    jobs = [(config_path, n, seed, i, with_true_model) for i in (range(n) if indices is None else indices)]
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_row, jobs)
        return
    with process_pool(workers) as pool:
        yield from pool.map(_row, jobs)


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| plant | flow true / id (L/min) | err | bias true / id (mA) | tau true / id (ms) | delay | "
            "val. fit | step ss err nominal / identified (mm) | tracking max err nominal / identified (mm) | "
            "step / tracking with the plant as model (mm) | fit s |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        t, v = r["truth"], r["values"]
        lines.append(
            f"| {r['variant']} | {t['rated_flow_l_min']:.3f} / {v['rated_flow_l_min']:.3f} | "
            f"{r['flow_error_percent']:+.2f} % | {t['valve_null_bias_ma']:+.3f} / {v['valve_null_bias_ma']:+.3f} | "
            f"{t['spool_time_constant_ms']:.2f} / {v['spool_time_constant_ms']:.2f} | "
            f"{t['delay_samples']:.0f} / {v['delay_samples']:.2f} | {r['validation_fit_percent']:.2f} % | "
            f"{r['nominal']['step']:.4f} / {r['identified']['step']:.4f} | "
            f"{r['nominal']['tracking']:.3f} / {r['identified']['tracking']:.3f} | "
            + (f"{r['true']['step']:.4f} / {r['true']['tracking']:.3f} | " if r["true"] else "- | ")
            + f"{r['fit'].wall_s:.1f} |")
    return "\n".join(lines)
