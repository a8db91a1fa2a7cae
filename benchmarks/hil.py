"""HIL speed: simulated seconds per wall second of a whole closed-loop run, per controller.

The baseline in the same run is the plant alone stepped at the loop period, so the
ratio says what the loop, the controller and the logging cost on top of the physics.
Run: python -m benchmarks.hil
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.config import Config, default_config_path, load_config
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil


def _plant_alone(config: Config, duration_s: float, x0_m: float) -> float:
    period = config.loop.period_s
    drv = LoopbackDriver(config.plant, config.encoder, period, None, x0_m)
    drv.open()
    n = int(round(duration_s / period))
    start = time.perf_counter()
    for _ in range(n):
        drv.read()
        drv.write(0.0, True)
    return duration_s / (time.perf_counter() - start)


def bench_hil(repeats: int = 3, scenario: str = "step", config: Config | None = None) -> dict[str, Any]:
    """Median simulated-s per wall-s for each controller, and the plant-alone baseline."""
    config = config or load_config(default_config_path())
    sc = load_scenario(scenario, config.plant.stroke_m)
    out: dict[str, Any] = {"scenario": sc.name, "sim_seconds": sc.duration_s, "repeats": repeats}
    base = statistics.median(_plant_alone(config, sc.duration_s, sc.initial_position_m) for _ in range(repeats))
    out["plant_alone_sim_s_per_wall_s"] = base
    for name in CONTROLLER_NAMES:
        if name not in config.controllers:
            continue
        speeds = []
        for _ in range(repeats):
            start = time.perf_counter()
            run_hil(config, sc, name)
            speeds.append(sc.duration_s / (time.perf_counter() - start))
        med = statistics.median(speeds)
        out[name] = {"sim_s_per_wall_s": med, "ratio_to_plant_alone": med / base}
    return out


if __name__ == "__main__":
    import json
    print(json.dumps(bench_hil(), indent=2))
