"""The cost of one simulated cycle, part by part: where a HIL run's time goes.

A `rtctl hil` run of the step scenario (S/D-Ob by default) is timed whole, then again with a
timer around each part the loop calls once per cycle (the driver's read and write, which step
the simulated servo; the input checks; the reference; the controller's update; the runaway
check; the output limits; the recorder; the timing check and wait). Each part's figure is its
time per cycle less the timer's own cost, measured on an empty call in the same run; what is
left of the whole cycle is the loop's own Python between them. Medians over repeats.
Run: python -m benchmarks.cycle
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

from rtctl.config import Config, default_config_path, load_config
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil


def _parts() -> dict[str, tuple[type, str]]:
    """Part name -> (class, method) timed at the class (every instance the run makes)."""
    from rtctl.controllers.pid import PID
    from rtctl.controllers.smc import SmcSOb
    from rtctl.drivers.backends.loopback import LoopbackDriver
    from rtctl.runtime.loop import ControlLoop
    from rtctl.runtime.runaway import RunawayMonitor
    from rtctl.runtime.safety import OutputLimits, SafetyMonitor
    from rtctl.runtime.supervisor import Supervisor
    from rtctl.telemetry.records import ArrayRecorder

    return {
        "driver read (the link's frame)": (LoopbackDriver, "read"),
        "driver write (the servo's period: device core, plant, encoder, disturbance)": (LoopbackDriver, "write"),
        "input checks": (SafetyMonitor, "__call__"),
        "supervisor: feedback judged": (Supervisor, "feedback_judged"),
        "controller update (S-Ob / S/D-Ob)": (SmcSOb, "update"),
        "controller update (PID)": (PID, "update"),
        "controller terms (the record's columns)": (SmcSOb, "terms"),
        "runaway check": (RunawayMonitor, "check"),
        "output limits": (OutputLimits, "apply"),
        "recorder": (ArrayRecorder, "record"),
        "wait: overruns, timing check, sleep": (ControlLoop, "_wait"),
    }


def _timed(fn: Callable[..., Any], bucket: list[int]) -> Callable[..., Any]:
    clock = time.perf_counter_ns

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            bucket[0] += clock() - t0
            bucket[1] += 1
    return wrapper


def _timer_cost_ns(n: int = 200_000) -> float:
    """The wrapper's own cost per call, on an empty function."""
    bucket = [0, 0]
    f = _timed(lambda: None, bucket)
    start = time.perf_counter_ns()
    for _ in range(n):
        f()
    return (time.perf_counter_ns() - start) / n - bucket[0] / n


def _one_run(config: Config, scenario: Any, controller: str) -> float:
    start = time.perf_counter()
    run = run_hil(config, scenario, controller)
    return (time.perf_counter() - start) / max(1, run.result.cycles) * 1e6


def bench_cycle(controller: str = "smc-sdob", scenario: str = "step", repeats: int = 5,
                config: Config | None = None) -> dict[str, Any]:
    """Median microseconds per cycle: the whole cycle, each part, and the loop's own rest."""
    config = config or load_config(default_config_path())
    sc = load_scenario(scenario, config.plant.stroke_m)
    _one_run(config, sc, controller)                       # kernels loaded, caches warm
    whole = statistics.median(_one_run(config, sc, controller) for _ in range(repeats))
    overhead_ns = _timer_cost_ns()
    parts = _parts()
    per_part: dict[str, list[float]] = {name: [] for name in parts}
    for _ in range(repeats):
        buckets = {name: [0, 0] for name in parts}
        saved = {name: getattr(cls, meth) for name, (cls, meth) in parts.items()}
        try:
            for name, (cls, meth) in parts.items():
                setattr(cls, meth, _timed(saved[name], buckets[name]))
            run = run_hil(config, sc, controller)
        finally:
            for name, (cls, meth) in parts.items():
                setattr(cls, meth, saved[name])
        cycles = max(1, run.result.cycles)
        for name, (ns, calls) in buckets.items():
            per_part[name].append(max(0.0, ns - calls * overhead_ns) / cycles * 1e-3)
    medians = {name: round(statistics.median(v), 3) for name, v in per_part.items() if max(v) > 0.0}
    # the driver's write includes the servo's step, which includes nothing timed above
    rest = whole - sum(medians.values())
    return {"controller": controller, "scenario": sc.name, "repeats": repeats,
            "cycle_us": round(whole, 3), "timer_cost_ns": round(overhead_ns, 1),
            "parts_us": medians, "loop_own_rest_us": round(rest, 3),
            "sim_s_per_wall_s": round(1e6 / whole * config.loop.period_s, 1)}


if __name__ == "__main__":
    import json
    print(json.dumps(bench_cycle(), indent=2))
