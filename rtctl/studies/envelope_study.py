"""`rtctl robustness --envelope`: the safety layer judged over the set and the operating envelope.

Two campaigns on the robustness engine (rtctl.studies.robustness: the same tasks, local
processes or Dask, one progress bar):

* **false trips**: every controller on the envelope's scenarios (`ENVELOPE_SCENARIOS`), on the
  nominal plant, Latin-hypercube rigs of the uncertainty set and its corners (low, high, weak:
  rtctl.studies.uncertainty.corner_variants), at each loop rate asked for. Inside the envelope
  nothing may latch, no runaway may trip, and the nozzle stays out of the soft zones and off
  the end stops. The set's disturbance scale is capped for the load scenarios: their loads are
  the envelope's own bounds, and a drawn scale of 1.3 would take them beyond it.
* **fault injection**: each kind of `FAULT_KINDS` injected into a move (`step`, at 0.4 s, mid
  move) and into a loaded hold (`hold-loaded`: 0.7 of stall, at 2 s), on the nominal plant, the
  corners and the first `fault_samples` rigs; each run reports the detection latency against
  its documented bound and the nozzle's excursion after detection
  (rtctl.studies.envelope_faults).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from rtctl.config import Config
from rtctl.hil.plant.faults import DEFAULT_DURATION_S, FaultSpec
from rtctl.reference.scenario import Scenario, load_scenario
from rtctl.studies.envelope_faults import WINDOW_S
from rtctl.studies.robustness import Progress, Task, make_tasks, run_tasks
from rtctl.studies.uncertainty import Variant, corner_variants, latin_hypercube, nominal_variant

__all__ = ["ENVELOPE_SCENARIOS", "FAULT_KINDS", "FAULT_PHASES", "EnvelopeStudy", "plan", "run_envelope"]

ENVELOPE_SCENARIOS = ("zigzag", "sine-1hz", "sine-2hz", "chirp", "load-step", "load-impulse")
FAULT_KINDS = ("freeze", "jump", "clock-freeze", "clock-rewind", "stale", "link-loss", "valve-stuck",
               "sign-error", "observer-divergence")
# (scenario, injection time): mid-move of the step (its move runs 0.2-0.75 s), and 1.5 s into the
# hold of the sustained load (taken at 0.5 s)
FAULT_PHASES: tuple[tuple[str, float], ...] = (("step", 0.4), ("hold-loaded", 2.0))
CORNER_NAMES = ("low corner", "high corner", "weak corner")


@dataclass
class EnvelopeStudy:
    """The tasks of both campaigns and, once run, every result in task order."""

    config: Config
    controllers: list[str]
    samples: int
    seed: int
    rates_hz: list[float]
    fault_samples: int
    tasks: list[Task] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)      # "false-trip" or "fault", per task
    results: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 1
    dask_address: str | None = None

    def rigs(self) -> int:
        return self.samples + len(CORNER_NAMES) + 1


def _rigs(config: Config, scenario: Scenario, samples: int, seed: int) -> list[Variant]:
    """Nominal, the Latin hypercube, the corners (indexed after the samples); a drawn
    disturbance scale is capped where it would take the scenario's load out of the envelope."""
    drawn = latin_hypercube(config, scenario, samples, seed) if samples else []
    cap = load_scale_cap(config, scenario)
    return [nominal_variant(config), *(_capped(v, cap) for v in [*drawn, *corner_variants(config, scenario, samples)])]


def load_scale_cap(config: Config, scenario: Scenario) -> float:
    """The largest disturbance scale that keeps the scenario's loads inside the envelope: its
    sudden change within load_step_share, its sustained force within load_share (of Ap Ps)."""
    env, d = config.envelope, scenario.disturbance
    stall = config.model.piston_area_m2 * config.model.supply_pressure_pa
    sustained = max(abs(d.constant_n) + abs(d.sine_amplitude_n),
                    abs(d.constant_n + d.step_n) if math.isinf(d.step_duration_s) else 0.0)
    caps = [math.inf]
    if d.step_n:
        caps.append(env.load_step_share * stall / abs(d.step_n))
    if sustained:
        caps.append(env.load_share * stall / sustained)
    return min(caps)


def _capped(v: Variant, cap: float) -> Variant:
    scale = v.values.get("disturbance_scale")
    if scale is None or scale <= cap:
        return v
    values = dict(v.values, disturbance_scale=cap)
    factors = dict(v.factors, disturbance_scale=cap)
    return Variant(v.index, MappingProxyType(values), MappingProxyType(factors))


def plan(config: Config, controllers: Sequence[str], samples: int, seed: int, rates_hz: Sequence[float],
         fault_samples: int, fault_kinds: Sequence[str] | None = None) -> EnvelopeStudy:
    """Both campaigns' tasks (no run yet); `fault_kinds` default: all of FAULT_KINDS."""
    study = EnvelopeStudy(config, list(controllers), samples, seed, list(rates_hz), fault_samples)
    stroke = config.plant.stroke_m
    for rate in rates_hz:
        for name in ENVELOPE_SCENARIOS:
            sc = load_scenario(name, stroke)
            tasks = make_tasks(config, sc, controllers, _rigs(config, sc, samples, seed), rate_hz=rate)
            study.tasks += tasks
            study.kinds += ["false-trip"] * len(tasks)
    for kind in fault_kinds if fault_kinds is not None else FAULT_KINDS:
        names = [c for c in controllers if kind != "observer-divergence" or c != "pid"]
        for name, at_s in FAULT_PHASES:
            sc = load_scenario(name, stroke)
            rigs = _rigs(config, sc, samples, seed)
            rigs = [rigs[0], *rigs[1:1 + min(fault_samples, samples)], *rigs[1 + samples:]]
            spec = FaultSpec(kind, at_s, DEFAULT_DURATION_S[kind])
            duration = max(sc.duration_s, at_s + WINDOW_S + 0.5)
            tasks = make_tasks(config, sc, names, rigs, duration_s=duration, faults=(spec,))
            study.tasks += tasks
            study.kinds += ["fault"] * len(tasks)
    return study


def run_envelope(study: EnvelopeStudy, *, workers: int = 1, dask_address: str | None = None,
                 dask_timeout_s: float = 5.0, progress: Progress | None = None) -> EnvelopeStudy:
    """Run every task of `study` (in place) and return it."""
    start = time.perf_counter()
    study.results = run_tasks(study.tasks, workers=workers, dask_address=dask_address,
                              dask_timeout_s=dask_timeout_s, progress=progress)
    study.wall_s = time.perf_counter() - start
    study.workers = workers
    study.dask_address = dask_address
    return study


def rig_name(study: EnvelopeStudy, index: int) -> str:
    """'nominal', 'sample K' or the corner's name."""
    if index < 0:
        return "nominal"
    if index >= study.samples:
        return CORNER_NAMES[index - study.samples]
    return f"sample {index}"
