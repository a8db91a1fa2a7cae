"""Worst-case tuning over the uncertainty set: a candidate's gains are judged on many rigs.

    rtctl tune-robust [--config FILE] [--controller NAME ...] [--scenario NAME ...]
                      [--samples N] [--seed S] [--workers K] [--set KEY=VALUE ...]
                      [--model KEY=VALUE ...] [--duration-s S] [--json]

runs every (controller, scenario, variant) of a Latin hypercube of the config's `uncertainty:`
set with the controllers designed on `model:` (only the simulated rig changes, as in
`rtctl.studies.uncertainty.apply_variant`) and prints, per controller and scenario, p50 / p95 / worst of
the figures the objective is made of, the failures, and the objective itself. `--set` overrides
one gain of the controllers' sections (`smc-sdob.observer.lipschitz_m_s3=5e4`), `--model` one
key of the nominal model (`rated_flow_l_min=6.0`), so that a search is a sequence of commands
whose every step can be rerun. `search` (below) wraps the same objective for scipy's optimisers.

The figures are computed here from the run's log, on the measured position (what a test rig
sees), because they must also judge runs that the honest metrics would call "not settled":

* ``max_error_mm``: max |x_d - y| from the evaluation's start;
* ``final_rms_mm``: RMS of x_d - y over the step's final window (the scenario's);
* ``iae_mm_s``: integral |x_d - y| dt from the evaluation's start;
* ``failed``: the run faulted, a state went non-finite, the true position entered a soft
  stroke zone (safety.soft_stroke_min/max_mm), or the error at the end exceeded
  ``LOST_MM`` after a step, or any tracking error exceeded ``TRACK_LOST_MM`` (the controller
  lost the reference: a runaway or a limit cycle).

Objective (smaller is better): for each scenario the p95 over the variants of its figure
divided by its target, summed, plus ``FAIL_PENALTY`` per failed run, so that no accuracy
can buy a single runaway.

How the shipped SMC gains were found (32 samples, seed 1, scenarios step, step-raw, tracking
and disturbance-step, `--duration-s 6`): the nominal tuning failed 23/32 (smc-sob) and 25/32
(smc-sdob) steps; the runs that failed had the valve's flow gain off by 20 % or more, and the
observer's x1^ ran away (observers.py explains why). A fixed L = 5e5 m/s^3 (mu3 above the
input-gain error at full current) failed none but cost the nominal steady state (S/D-Ob 0.008
instead of 0.0001 mm); scheduling L on the current (`--set smc-sdob.observer.input_gain_error=R`)
keeps both: R = 0.25 runs away at flow x1.4, 0.45 (the set's |k_u error|) fails none.
The paper's PID ki = 0.5 touched the soft stroke zone on 3 of 41 tracking rigs; ki = 0.3
on none. Verified on 200 samples (seed 1, full scenarios): no failure of smc-sob / smc-sdob
on step, step-raw, tracking, disturbance-step, nor of the PID on tracking and step-raw.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtctl.core.units import MA, MM

__all__ = ["Candidate", "RunFigures", "run_figures", "evaluate_candidate", "read_log", "objective",
           "summarise", "parse_overrides", "result_document", "report_lines", "LOST_MM", "FAIL_PENALTY",
           "TARGETS_MM"]

LOST_MM = 5.0          # step: error at the end beyond which the controller has lost the reference
TRACK_LOST_MM = 30.0   # tracking: an error near the 35 mm amplitude is a runaway, not a lag
FAIL_PENALTY = 100.0   # per failed run: more than any accuracy term can be worth
# Figure each scenario is judged on, and its target (issue 9's figures where it gives one).
TARGETS_MM: dict[str, tuple[str, float]] = {
    "step": ("final_rms_mm", 0.05),
    "step-raw": ("final_rms_mm", 0.05),
    "tracking": ("max_error_mm", 2.0),
    "disturbance-step": ("iae_mm_s", 1.0),
}


@dataclass(frozen=True)
class Candidate:
    """What is being tried: overrides of the controllers' sections (dotted keys, config units)
    and of the nominal model's keys (the `model:` section's names and units)."""

    gains: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    model: Mapping[str, float] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class RunFigures:
    controller: str
    scenario: str
    variant: int
    max_error_mm: float
    final_rms_mm: float
    iae_mm_s: float
    sum_abs_du_ma: float
    failed: bool
    cause: str


def _set_dotted(tree: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    node = tree
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ValueError(f"{dotted}: {k} is not a section")
    node[keys[-1]] = value


def candidate_data(data: Mapping[str, Any], cand: Candidate) -> dict[str, Any]:
    """The config's YAML tree with the candidate's overrides applied."""
    import copy

    out = copy.deepcopy(dict(data))
    ctl = out.setdefault("controllers", {})
    for dotted, value in cand.gains.items():
        _set_dotted(ctl, dotted, value)
    model = dict(out.get("model") or {})
    model.update(cand.model)
    out["model"] = model
    return out


def run_figures(config: Any, scenario: Any, controller: str, variant_index: int,
                duration_s: float | None = None) -> RunFigures:
    """One HIL run of `controller` on (`config`, `scenario`) as given (a variant already applied)."""
    from rtctl.studies.hil_run import run_hil

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        run = run_hil(config, scenario, controller, duration_s=duration_s)
    rec = run.recorder
    t = rec.column("t_s")
    y = rec.column("y_meas_m")
    xt = rec.column("x_true_m")
    r = rec.column("x_ref_m")
    u = rec.column("u_a")
    safety = config.safety
    e = r - y
    if scenario.step is not None:
        t0 = scenario.step.t_step_s
    else:
        t0 = scenario.tracking_from_s
    sel = t >= t0 - 1e-9
    cause = ""
    finite = bool(np.all(np.isfinite(y)) and np.all(np.isfinite(u)) and np.all(np.isfinite(xt)))
    if run.result.fault is not None:
        cause = f"fault: {run.result.fault}"
    elif run.runaway is not None:   # the supervision handed over to the fallback: a failure here
        cause = f"runaway: {run.runaway['cause']}"
    elif not finite:
        cause = "non-finite"
    elif (np.min(xt) < safety.soft_stroke_min_m or np.max(xt) > safety.soft_stroke_max_m):
        cause = "soft-limit contact"
    ae = np.abs(e[sel]) if finite else np.array([math.inf])
    max_err = float(np.max(ae))
    iae = float(np.sum(ae[1:] * np.diff(t[sel]))) if finite else math.inf
    if scenario.step is not None:
        w = t >= t[-1] - scenario.final_window_s - 1e-9
        final_rms = float(np.sqrt(np.mean(e[w] ** 2))) if finite else math.inf
    else:
        final_rms = math.nan
    if not cause and scenario.step is not None:
        end = t >= t[-1] - 0.2
        if float(np.max(np.abs(e[end]))) > LOST_MM * MM:
            cause = "lost the reference"
    elif not cause and max_err > TRACK_LOST_MM * MM:
        cause = "lost the reference"
    du = float(np.sum(np.abs(np.diff(u)))) if finite else math.inf
    return RunFigures(controller, scenario.name, variant_index, max_err / MM, final_rms / MM,
                      iae / MM, du / MA, bool(cause), cause)


# --- the campaign, in a pool of worker processes ----------------------------------------------

_W: dict[str, Any] = {}


def _init_worker(config_path: str, cand: Candidate, scenarios: Sequence[str], samples: int,
                 seed: int, duration_s: float | None) -> None:
    from rtctl.config import load_config_data, parse_config
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.uncertainty import latin_hypercube
    from pathlib import Path

    data = candidate_data(load_config_data(Path(config_path)), cand)
    cfg = parse_config(data, config_path)
    _W["config"] = cfg
    _W["duration"] = duration_s
    _W["scenarios"] = {}
    for name in scenarios:
        sc = load_scenario(name, cfg.plant.stroke_m)
        _W["scenarios"][name] = (sc, latin_hypercube(cfg, sc, samples, seed))


def _init_pool_worker(*init: Any) -> None:
    """A pool worker: `_init_worker` at a lower priority (never the calling process itself,
    which may be a test session whose real-time tests follow)."""
    try:
        os.nice(10)
    except OSError:
        pass
    _init_worker(*init)


def _job(args: tuple[str, str, int]) -> RunFigures:
    from rtctl.studies.uncertainty import apply_variant, nominal_variant

    controller, scenario, index = args
    cfg = _W["config"]
    sc, variants = _W["scenarios"][scenario]
    v = nominal_variant(cfg) if index < 0 else variants[index]
    c, s = apply_variant(cfg, sc, v)
    dur = _W["duration"]
    if dur is not None and s.step is not None:
        dur = max(dur, s.step.t_step_s + s.final_window_s + 1.0)
    try:
        return run_figures(c, s, controller, index, dur if dur is not None and dur < s.duration_s else None)
    except (ValueError, ArithmeticError) as exc:   # a diverged state can raise in the model
        return RunFigures(controller, scenario, index, math.inf, math.inf, math.inf, math.inf,
                          True, f"raised: {exc}")


def evaluate_candidate(config_path: str, cand: Candidate, controllers: Sequence[str],
                       scenarios: Sequence[str], samples: int, seed: int = 1, workers: int = 2,
                       duration_s: float | None = None, nominal: bool = False,
                       progress: bool = False, log_path: str | None = None,
                       first: int = 0) -> list[RunFigures]:
    """Every (controller, scenario, variant) of the campaign; `nominal` runs the documented
    plant alone (variant -1) instead of the samples. `log_path` gets one JSON line per run
    as it completes (`--summarise FILE` reads it back); `first` skips the variants before it
    (to resume a campaign that was cut short)."""
    indices = [-1] if nominal else list(range(first, samples))
    # variant-major: a campaign cut short still covers every (controller, scenario) pair
    jobs = [(c, s, i) for i in indices for c in controllers for s in scenarios]
    init = (config_path, cand, tuple(scenarios), max(samples, 1), seed, duration_s)
    out: list[RunFigures] = []
    log = open(log_path, "a", encoding="utf-8") if log_path else None
    try:
        if workers <= 1:
            _init_worker(*init)
            _collect(map(_job, jobs), len(jobs), out, log, progress)
        else:
            import multiprocessing as mp

            with mp.get_context("fork").Pool(workers, _init_pool_worker, init) as pool:
                _collect(pool.imap(_job, jobs, chunksize=2), len(jobs), out, log, progress)
    finally:
        if log is not None:
            log.close()
    return out


def _collect(results: Iterable[RunFigures], n: int, out: list[RunFigures], log: Any,
             progress: bool) -> None:
    for k, r in enumerate(results):
        out.append(r)
        if log is not None:
            log.write(json.dumps(dataclasses.asdict(r)) + "\n")
            log.flush()
        if progress:
            print(f"\r{k + 1}/{n}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)


def read_log(path: str) -> list[RunFigures]:
    """The runs a `log_path` file holds (a campaign cut short is summarised as far as it got)."""
    with open(path, encoding="utf-8") as f:
        return [RunFigures(**json.loads(line)) for line in f if line.strip()]


def _pct(values: Iterable[float], q: float) -> float:
    a = np.asarray([v for v in values if not math.isnan(v)], dtype=float)
    if a.size == 0:
        return math.nan
    return float(np.percentile(a, q)) if np.all(np.isfinite(a)) or q < 100 else math.inf


def summarise(runs: Sequence[RunFigures]) -> dict[str, dict[str, dict[str, Any]]]:
    """controller -> scenario -> {runs, failed, causes, p50/p95/worst of each figure, worst variant}."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    keys = ("max_error_mm", "final_rms_mm", "iae_mm_s", "sum_abs_du_ma")
    for r in runs:
        out.setdefault(r.controller, {}).setdefault(r.scenario, {"_runs": []})["_runs"].append(r)
    for c, per in out.items():
        for s, row in per.items():
            rs = row.pop("_runs")
            row["runs"] = len(rs)
            row["failed"] = sum(r.failed for r in rs)
            row["causes"] = sorted({r.cause for r in rs if r.failed})
            row["failed_variants"] = [r.variant for r in rs if r.failed]
            for k in keys:
                vals = [getattr(r, k) for r in rs]
                if all(math.isnan(v) for v in vals):
                    continue
                row[k] = {"p50": _pct(vals, 50), "p95": _pct(vals, 95),
                          "worst": max(v for v in vals if not math.isnan(v))}
            fig = TARGETS_MM.get(s, ("max_error_mm", 1.0))[0]
            worst = max(rs, key=lambda r: (r.failed, getattr(r, fig)))
            row["worst_variant"] = worst.variant
    return out


def objective(runs: Sequence[RunFigures]) -> float:
    """Sum over (controller, scenario) of p95(figure) / target, plus FAIL_PENALTY per failure."""
    total = 0.0
    for c, per in summarise(runs).items():
        for s, row in per.items():
            fig, target = TARGETS_MM.get(s, ("max_error_mm", 1.0))
            p95 = row[fig]["p95"] if fig in row else math.inf
            total += min(p95 / target, 1e3) + FAIL_PENALTY * row["failed"]
    return total


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """KEY=VALUE items as a mapping (a number, true/false, else the text); ValueError if one is not."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{item!r}: expected KEY=VALUE")
        try:
            out[key] = float(value)
        except ValueError:
            out[key] = {"true": True, "false": False}.get(value.lower(), value)
    return out


def result_document(runs: Sequence[RunFigures], cand: Candidate, samples: int, seed: int) -> dict[str, Any]:
    """The campaign's result as one JSON-able object: the candidate, the objective, the summary."""
    return {"samples": samples, "seed": seed, "candidate": {"gains": dict(cand.gains), "model": dict(cand.model)},
            "objective": objective(runs), "summary": summarise(runs)}


def report_lines(doc: Mapping[str, Any]) -> list[str]:
    """`result_document` as text: a line per controller and scenario (p50/p95/worst of each
    figure, the failures, the worst variant), then the objective."""
    lines = []
    for c, per in doc["summary"].items():
        for s, row in per.items():
            cells = []
            for k in ("max_error_mm", "final_rms_mm", "iae_mm_s", "sum_abs_du_ma"):
                if k in row:
                    v = row[k]
                    cells.append(f"{k[:-3]} {v['p50']:.3g}/{v['p95']:.3g}/{v['worst']:.3g}")
            fails = f"failed {row['failed']}/{row['runs']}"
            if row["failed"]:
                fails += f" {row['causes']} variants {row['failed_variants'][:8]}"
            lines.append(f"{c:9s} {s:16s} {'  '.join(cells)}  {fails}  worst #{row['worst_variant']}")
    lines.append(f"objective {doc['objective']:.4g}")
    return lines
