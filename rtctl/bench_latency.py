"""Wake-up latency of the daemon's loop beside cyclictest, same period and priority.

    python -m rtctl.bench_latency [--seconds 60] [--priority 80] [--cpu N] [--json]

Runs the full daemon (loopback driver, PID, telemetry ring and writer, no control
socket) for `seconds` at the config's rate, then `cyclictest` (Debian: rt-tests) with
the same period, SCHED_FIFO priority, CPU and mlockall. Reports p50/p99/p99.9/max in
microseconds, with cyclictest's convention (1 us bins, truncated):

* rtctl wake_latency: deadline -> the cycle starts (after the sleep and the bounded spin);
* rtctl sleep_overshoot: how late the OS ended the loop's sleep, the figure cyclictest
  measures for its own clock_nanosleep (the spin margin is there to absorb it);
* rtctl deadline_misses: periods skipped because a cycle ended after the next deadline.
Target on an idle machine: rtctl's wake-latency p99 <= cyclictest's p99, zero misses.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
from typing import Any

import numpy as np

from rtctl.clock import percentile_from_counts

_QUANTILES = (("p50", 0.5), ("p99", 0.99), ("p99.9", 0.999))


def parse_cyclictest(text: str) -> dict[str, Any]:
    """cyclictest -q -h N output (one thread) -> counts, overflows, max and percentiles (us)."""
    bins: dict[int, int] = {}
    overflows = 0
    max_us = math.nan
    for line in text.splitlines():
        line = line.strip()
        m = re.fullmatch(r"(\d+)\s+(\d+)", line)
        if m:
            bins[int(m.group(1))] = bins.get(int(m.group(1)), 0) + int(m.group(2))
        elif line.startswith("# Histogram Overflows:"):
            overflows = int(line.split(":")[1].split()[0])
        elif line.startswith("# Max Latencies:"):
            max_us = float(line.split(":")[1].split()[0])
    if not bins:
        raise ValueError("no histogram in the cyclictest output")
    counts = np.zeros(max(bins) + 2, dtype=np.int64)
    for i, c in bins.items():
        counts[i] = c
    counts[-1] = overflows
    out: dict[str, Any] = {name: percentile_from_counts(counts, q, 1e-6, max_us * 1e-6) * 1e6
                           for name, q in _QUANTILES}
    out["max"] = max_us
    out["count"] = int(counts.sum())
    out["overflows"] = overflows
    return out


def run_cyclictest(seconds: float, period_us: int, priority: int, cpu: int | None,
                   hist_max_us: int = 20000) -> dict[str, Any]:
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"available": False, "error": "cyclictest not found (Debian package rt-tests)"}
    loops = max(1, int(round(seconds * 1e6 / period_us)))
    cmd = [exe, "-m", "-q", "-t", "1", "-i", str(period_us), "-l", str(loops), "-h", str(hist_max_us)]
    cmd += ["-p", str(priority)] if priority > 0 else []
    cmd += ["-a", str(cpu)] if cpu is not None else []
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 2 + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"available": False, "error": f"{type(exc).__name__}: {exc}", "command": " ".join(cmd)}
    if proc.returncode != 0:
        return {"available": False, "error": proc.stderr.strip().splitlines()[-1:] or "failed",
                "command": " ".join(cmd)}
    try:
        result = parse_cyclictest(proc.stdout)
    except ValueError as exc:
        return {"available": False, "error": str(exc), "command": " ".join(cmd)}
    return {"available": True, "command": " ".join(cmd), "latency_us": result}


def run_rtctl(seconds: float, priority: int, cpu: int | None, spin_us: float | None,
              config_path: str | None, controller: str) -> dict[str, Any]:
    from rtctl import rt_os
    from rtctl.config import default_config_path, load_config
    from rtctl.daemon import Daemon, RunOptions

    config = load_config(config_path or default_config_path())
    rt = rt_os.RtSettings(sched_fifo_priority=priority, cpu_affinity=(cpu,) if cpu is not None else (),
                          mlockall=True, gc_freeze=True)
    options = RunOptions(driver="loopback", controller=controller, log_path=os.devnull, duration_s=seconds,
                         serve=False, rt=rt, spin_s=spin_us * 1e-6 if spin_us is not None else None)
    daemon = Daemon(config, options)
    daemon.run()
    loop = daemon.loop
    st = daemon.rt_state
    return {"cycles": loop.result.cycles, "deadline_misses": loop.result.overruns,
            "wake_latency_us": loop.latency.summary_us(), "sleep_overshoot_us": loop.overshoot.summary_us(),
            "compute_us": loop.compute.summary_us(), "spin_us": daemon.clock.spin_s * 1e6,
            "dropped_records": daemon.ring.dropped,
            "rt_applied": list(st.applied) if st else [], "rt_failed": list(st.failed) if st else []}


def bench_latency(seconds: float = 60.0, *, priority: int = 80, cpu: int | None = None,
                  spin_us: float | None = None, config_path: str | None = None, controller: str = "pid",
                  cyclictest: bool = True) -> dict[str, Any]:
    """Both measurements, with the same period and priority; JSON-able."""
    from rtctl.config import default_config_path, load_config

    rate = load_config(config_path or default_config_path()).loop.rate_hz
    period_us = int(round(1e6 / rate))
    out: dict[str, Any] = {"seconds": seconds, "rate_hz": rate, "period_us": period_us, "priority": priority,
                           "cpu": cpu, "rtctl": run_rtctl(seconds, priority, cpu, spin_us, config_path, controller)}
    if cyclictest:
        out["cyclictest"] = run_cyclictest(seconds, period_us, priority, cpu)
        ct = out["cyclictest"]
        if ct.get("available"):
            ours = out["rtctl"]["wake_latency_us"]["p99"]
            out["p99_not_worse_than_cyclictest"] = bool(ours <= ct["latency_us"]["p99"])
    out["zero_deadline_misses"] = out["rtctl"]["deadline_misses"] == 0
    return out


def _fmt(v: Any) -> str:
    return f"{v:9.1f}" if isinstance(v, float) and math.isfinite(v) else f"{str(v):>9s}"


def report(res: dict[str, Any]) -> str:
    lines = [f"latency at {res['rate_hz']:g} Hz ({res['period_us']} us), {res['seconds']:g} s, "
             f"SCHED_FIFO priority {res['priority']}, cpu {res['cpu'] if res['cpu'] is not None else 'any'}",
             f"{'us':28s}{'p50':>9s}{'p99':>9s}{'p99.9':>9s}{'max':>9s}{'count':>9s}"]
    r = res["rtctl"]
    rows = [("rtctl wake latency", r["wake_latency_us"]), ("rtctl sleep overshoot", r["sleep_overshoot_us"]),
            ("rtctl compute", r["compute_us"])]
    ct = res.get("cyclictest")
    if ct is not None and ct.get("available"):
        rows.append(("cyclictest", ct["latency_us"]))
    for name, s in rows:
        lines.append(f"{name:28s}" + "".join(_fmt(s.get(k)) for k in ("p50", "p99", "p99.9", "max"))
                     + f"{s.get('count', 0):9d}")
    lines.append(f"rtctl deadline misses: {r['deadline_misses']} in {r['cycles']} cycles "
                 f"(spin {r['spin_us']:g} us); dropped records: {r['dropped_records']}")
    for msg in r["rt_failed"]:
        lines.append(f"rtctl: {msg}")
    if ct is not None and not ct.get("available"):
        lines.append(f"cyclictest: {ct.get('error')}")
    if "p99_not_worse_than_cyclictest" in res:
        lines.append(f"target: p99 no worse than cyclictest's: {'yes' if res['p99_not_worse_than_cyclictest'] else 'NO'}; "
                     f"zero deadline misses: {'yes' if res['zero_deadline_misses'] else 'NO'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rtctl.bench_latency", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority for both (0: none)")
    p.add_argument("--cpu", type=int, help="pin both to this CPU")
    p.add_argument("--spin-us", type=float, help="the loop's spin margin (default: the config's)")
    p.add_argument("--config", help="config YAML (default: configs/testbed.yaml)")
    p.add_argument("--controller", default="pid")
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = p.parse_args(argv)
    import logging

    logging.basicConfig(stream=sys.stderr, level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    res = bench_latency(args.seconds, priority=args.priority, cpu=args.cpu, spin_us=args.spin_us,
                        config_path=args.config, controller=args.controller, cyclictest=not args.no_cyclictest)
    if args.json:
        from rtctl.control_socket import _clean
        print(json.dumps(_clean(res)))
    else:
        print(report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
