"""Cost of one `update()` of each controller, against simple-pid as the baseline, and of the
runaway supervision's per-cycle check (`RunawayMonitor.check` with the controller's innovation)
beside it.

    python -m benchmarks.controllers [--repeats N] [--config PATH]

Every controller sees the same pre-computed cycle inputs (a tracking reference and a
quantised position a few counts off it), so only `update()` itself is timed. `kernels` says
whether the control laws ran compiled (`RTCTL_JIT=0` times them as Python), and
`<name>_vs_simple_pid` is each median over simple-pid's of the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from rtctl.reference import RefSample, Sine
from rtctl.core.text import first_line

__all__ = ["bench_controllers", "main"]


def _inputs(n: int, dt_s: float, resolution_m: float) -> tuple[list[RefSample], list[float]]:
    ref = Sine(0.0375, 0.035, 0.2, 0.0, 1.0)
    refs, ys = [], []
    for k in range(n):
        r = RefSample()
        ref.sample(k * dt_s, r)
        refs.append(r)
        # a measured position 0..2 counts behind the reference, as in closed loop
        ys.append(math.floor((r.x_m - (k % 3) * resolution_m) / resolution_m + 0.5) * resolution_m)
    return refs, ys


def _median_us(samples_ns: list[int]) -> float:
    s = sorted(samples_ns)
    return s[len(s) // 2] * 1e-3


def _time_simple_pid(cfg: Any, refs: list[RefSample], ys: list[float], dt: float, times: list[int]) -> None:
    """simple_pid.PID with the shipped PID gains on the same normalised inputs: ns per call into `times`."""
    from simple_pid import PID as SimplePID

    g = cfg.controllers["pid"]
    stroke = cfg.model.stroke_m
    base = SimplePID(g.kp, g.ki_per_s, g.kd_s, setpoint=refs[0].x_m / stroke, sample_time=None,
                     output_limits=(-1.0, 1.0))
    clock = time.perf_counter_ns
    for k in range(len(refs)):
        sp = refs[k].x_m / stroke
        yn = ys[k] / stroke
        t0 = clock()
        base.setpoint = sp
        base(yn, dt)
        times[k] = clock() - t0


def bench_controllers(repeats: int = 20000,
                      config_path: str | Path | None = None) -> dict[str, float | str]:
    """Median and 99th-percentile `update()` times (us) of pid, smc-sob, smc-sdob and of
    `simple_pid.PID(sample_time=None)` on the same inputs, in one run, and each median's ratio
    to simple-pid's; with each controller the median time of the loop's runaway check on its
    output (`<name>_runaway_check_median_us`)."""
    from rtctl.config import default_config_path, load_config
    from rtctl.controllers import make_controller
    from rtctl.core.jit import jit_status
    from rtctl.runtime.runaway import RunawayMonitor

    cfg = load_config(config_path or default_config_path())
    dt = 1.0 / cfg.loop.rate_hz
    refs, ys = _inputs(repeats, dt, cfg.encoder.resolution_m)
    times = [0] * repeats
    times_rw = [0] * repeats
    safety = cfg.safety
    clock = time.perf_counter_ns
    out: dict[str, float | str] = {"repeats": float(repeats), "rate_hz": cfg.loop.rate_hz,
                                   "kernels": jit_status()}

    for name in ("pid", "smc-sob", "smc-sdob"):
        ctl = make_controller(name, cfg.controllers, cfg.model, dt, cfg.limits.current_limit_a)
        ctl.reset(refs[0], ys[0], 0.0)
        update = ctl.update
        check = RunawayMonitor(safety, dt).check
        u = 0.0
        lim = cfg.limits.current_limit_a
        for k in range(repeats):
            r = refs[k]
            y = ys[k]
            t0 = clock()
            u = update(r, y, u, dt)
            t1 = clock()
            check(r.x_m, y, ctl.innovation_m(), k * dt)
            times_rw[k] = clock() - t1
            times[k] = t1 - t0
            u = lim if u > lim else (-lim if u < -lim else u)
        key = name.replace("-", "_")
        out[f"{key}_runaway_check_median_us"] = _median_us(times_rw)
        out[f"{key}_median_us"] = _median_us(times)
        out[f"{key}_p99_us"] = sorted(times)[int(0.99 * (repeats - 1))] * 1e-3

    _time_simple_pid(cfg, refs, ys, dt, times)
    base_us = _median_us(times)
    out["simple_pid_median_us"] = base_us
    out["simple_pid_p99_us"] = sorted(times)[int(0.99 * (repeats - 1))] * 1e-3
    for key in ("pid", "smc_sob", "smc_sdob"):
        out[f"{key}_vs_simple_pid"] = round(float(out[f"{key}_median_us"]) / base_us, 3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.controllers",
                                 description=first_line(__doc__))
    ap.add_argument("--repeats", type=int, default=20000)
    ap.add_argument("--config", default=None)
    args = ap.parse_args(argv)
    print(json.dumps(bench_controllers(args.repeats, args.config), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
