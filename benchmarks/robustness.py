"""Robustness campaign speed: the 200-sample, 3-controller step campaign on this machine's
cores beside the same samples run serially in one process.

Also the CPU time of one run per controller (median over repeats), from which the wall
time on k idle cores would be runs x CPU per run / k, and the machine's load average
during the measurement (other processes on the cores lengthen the wall times alike).
Run: python -m benchmarks.robustness
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from typing import Any

from rtctl.config import Config, default_config_path, load_config
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.studies.robustness import default_workers, run_campaign
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil

TARGET_WALL_S = 60.0   # the target on 2 cores


def _note(text: str) -> None:
    """A figure as soon as it is measured (the section takes minutes)."""
    print(f"   {text}", file=sys.stderr, flush=True)


def _cpu_per_run(config: Config, scenario, repeats: int) -> dict[str, float]:
    out = {}
    for name in CONTROLLER_NAMES:
        times = []
        for _ in range(repeats):
            start = time.process_time()
            run_hil(config, scenario, name)
            times.append(time.process_time() - start)
        out[name] = statistics.median(times)
    return out


def bench_robustness(samples: int = 200, seed: int = 1, repeats: int = 1,
                     config: Config | None = None) -> dict[str, Any]:
    """Median wall time of the campaign on all cores and serially (`repeats` each), their ratio."""
    config = config or load_config(default_config_path())
    sc = load_scenario("step", config.plant.stroke_m)
    cores = default_workers()
    load_before = os.getloadavg()[0]
    cpu = _cpu_per_run(config, sc, repeats=5)
    runs = samples * len(CONTROLLER_NAMES) + len(CONTROLLER_NAMES)   # + the nominal runs
    parallel, serial = [], []
    results = []
    _note(f"CPU per run: {cpu}")
    for _ in range(repeats):
        c = run_campaign(config, [sc], CONTROLLER_NAMES, samples, seed, workers=cores)
        parallel.append(c.wall_s)
        results.append(c.runs)
        _note(f"{runs} runs on {cores} worker(s): {c.wall_s:.1f} s (load {os.getloadavg()[0]:.1f})")
        c = run_campaign(config, [sc], CONTROLLER_NAMES, samples, seed, workers=1)
        serial.append(c.wall_s)
        results.append(c.runs)
        _note(f"{runs} runs serially: {c.wall_s:.1f} s (load {os.getloadavg()[0]:.1f})")
    wall = statistics.median(parallel)
    base = statistics.median(serial)
    return {
        "scenario": sc.name, "samples": samples, "controllers": len(CONTROLLER_NAMES), "runs": runs,
        "repeats": repeats, "cores": cores,
        "cpu_s_per_run": cpu,
        "ideal_wall_s_on_idle_cores": runs * statistics.mean(cpu.values()) / cores,
        "parallel_wall_s": wall, "serial_wall_s": base, "speedup": base / wall,
        "parallel_efficiency": base / wall / cores,
        "target_wall_s": TARGET_WALL_S, "target_met": wall <= TARGET_WALL_S,
        "identical_results": all(r == results[0] for r in results),
        "load_average_1min": [load_before, os.getloadavg()[0]],
    }


if __name__ == "__main__":
    import json
    print(json.dumps(bench_robustness(), indent=2))
