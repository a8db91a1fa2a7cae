"""Wake-up latency of the daemon's loop beside cyclictest, same period and priority.

    python -m benchmarks.latency [--seconds 60] [--priority 80] [--cpu N] [--rounds 6] [--json]

Runs the full daemon (loopback driver, PID, telemetry ring and writer, no control
socket) and `cyclictest` (Debian: rt-tests) with the same period, SCHED_FIFO priority,
CPU, mlockall and /dev/cpu_dma_latency = 0 (cyclictest's default), for `seconds` each. The time is split into `rounds` that alternate
the two (ABBA order), so that a machine whose load drifts treats both alike; the
histograms are summed. Reports p50/p99/p99.9/max in microseconds with cyclictest's
convention (1 us bins, truncated):

* rtctl wake latency: deadline -> the cycle starts (after the sleep and the bounded spin);
* rtctl sleep overshoot: how late the OS ended the loop's sleep, the figure cyclictest
  measures for its own clock_nanosleep (the spin margin is there to absorb it);
* rtctl deadline misses: periods skipped because a cycle ended after the next deadline.
Target on an idle machine: rtctl's wake-latency p99 <= cyclictest's p99, zero misses.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from typing import Any

import numpy as np

from rtctl.runtime.clock import percentile_from_counts
from rtctl.core.text import first_line

_QUANTILES = (("p50", 0.5), ("p99", 0.99), ("p99.9", 0.999))
HIST_MAX_US = 20000  # histogram range of both (rtctl.runtime.clock.TimingHistogram's default 20 ms)


class Hist:
    """A 1 us histogram (last bin: overflow) with its exact max, summable over rounds."""

    def __init__(self, counts: np.ndarray | None = None, max_us: float = math.nan) -> None:
        self.counts = np.zeros(HIST_MAX_US + 1, dtype=np.int64) if counts is None else counts
        self.max_us = max_us

    def add(self, other: "Hist") -> None:
        n = max(len(self.counts), len(other.counts))
        a = np.zeros(n, dtype=np.int64)
        b = np.zeros(n, dtype=np.int64)
        a[:len(self.counts) - 1] = self.counts[:-1]
        a[-1] += self.counts[-1]
        b[:len(other.counts) - 1] = other.counts[:-1]
        b[-1] += other.counts[-1]
        self.counts = a + b
        self.max_us = float(np.nanmax([self.max_us, other.max_us]))

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {name: round(percentile_from_counts(self.counts, q, 1e-6, self.max_us * 1e-6) * 1e6, 3)
                               for name, q in _QUANTILES}
        out["max"] = self.max_us
        out["count"] = int(self.counts.sum())
        out["overflows"] = int(self.counts[-1])
        return out


def _from_timing(h: Any) -> Hist:
    """A rtctl.runtime.clock.TimingHistogram (1 us bins) as a Hist."""
    return Hist(h.counts(), h.max_s * 1e6 if h.count else math.nan)


def parse_cyclictest_hist(text: str) -> Hist:
    """cyclictest -q -h N output (one thread) -> its histogram."""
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
    return Hist(counts, max_us)


def parse_cyclictest(text: str) -> dict[str, Any]:
    """cyclictest -q -h N output -> count, overflows, max and percentiles (us)."""
    return parse_cyclictest_hist(text).summary()


def cyclictest_command(seconds: float, period_us: int, priority: int, cpu: int | None) -> list[str] | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    loops = max(1, int(round(seconds * 1e6 / period_us)))
    cmd = [exe, "-m", "-q", "-t", "1", "-i", str(period_us), "-l", str(loops), "-h", str(HIST_MAX_US)]
    cmd += ["-p", str(priority)] if priority > 0 else []
    cmd += ["-a", str(cpu)] if cpu is not None else []
    return cmd


def run_cyclictest(cmd: list[str], seconds: float) -> Hist:
    """One cyclictest run; RuntimeError with one line when it fails."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 2 + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RuntimeError(f"{type(exc).__name__}: {exc}") from None
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines()
        raise RuntimeError(lines[-1] if lines else f"exit status {proc.returncode}")
    try:
        return parse_cyclictest_hist(proc.stdout)
    except ValueError as exc:
        raise RuntimeError(str(exc)) from None


def run_rtctl(seconds: float, priority: int, cpu: int | None, spin_us: float | None,
              config_path: str | None, controller: str) -> dict[str, Any]:
    """One daemon run on the loopback plant (no socket; the log to a temporary file, as a run
    writes it: the daemon refuses a log that is not a regular file)."""
    from rtctl.runtime import rt_os
    from rtctl.config import default_config_path, load_config
    from rtctl.daemon.parts import RunOptions
    from rtctl.daemon.service import Daemon

    config = load_config(config_path or default_config_path())
    # As cyclictest by default: mlockall and /dev/cpu_dma_latency held at 0.
    rt = rt_os.RtSettings(sched_fifo_priority=priority, cpu_affinity=(cpu,) if cpu is not None else (),
                          mlockall=True, cpu_dma_latency_us=0, gc_freeze=True)
    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions(driver="loopback", controller=controller, log_path=os.path.join(tmp, "latency.csv"),
                             duration_s=seconds, serve=False, rt=rt,
                             spin_s=spin_us * 1e-6 if spin_us is not None else None)
        daemon = Daemon(config, options)
        daemon.run()
    loop = daemon.loop
    st = daemon.rt_state
    return {"cycles": loop.result.cycles, "deadline_misses": loop.result.overruns,
            "wake": _from_timing(loop.latency), "overshoot": _from_timing(loop.overshoot),
            "compute": _from_timing(loop.compute), "spin_us": round(daemon.clock.spin_s * 1e6, 3),
            "dropped_records": daemon.ring.dropped, "fault": str(daemon.supervisor.latched) if daemon.supervisor.latched else None,
            "rt_applied": list(st.applied) if st else [], "rt_failed": list(st.failed) if st else []}


def bench_latency(seconds: float = 60.0, *, priority: int = 80, cpu: int | None = None,
                  spin_us: float | None = None, config_path: str | None = None, controller: str = "pid",
                  cyclictest: bool = True, rounds: int = 6) -> dict[str, Any]:
    """Both measurements, `seconds` each, same period and priority, in alternating rounds; JSON-able."""
    from rtctl.config import default_config_path, load_config

    rate = load_config(config_path or default_config_path()).loop.rate_hz
    period_us = int(round(1e6 / rate))
    rounds = max(1, rounds)
    chunk = seconds / rounds
    cmd = cyclictest_command(chunk, period_us, priority, cpu) if cyclictest else None
    wake, over, comp, ct = Hist(), Hist(), Hist(), Hist()
    ours: dict[str, Any] = {"cycles": 0, "deadline_misses": 0, "dropped_records": 0, "faults": []}
    ct_error = None if cmd is not None or not cyclictest else "cyclictest not found (Debian package rt-tests)"

    def ours_round() -> None:
        r = run_rtctl(chunk, priority, cpu, spin_us, config_path, controller)
        wake.add(r["wake"])
        over.add(r["overshoot"])
        comp.add(r["compute"])
        for key in ("cycles", "deadline_misses", "dropped_records"):
            ours[key] += r[key]
        if r["fault"]:
            ours["faults"].append(r["fault"])
        ours.update(spin_us=r["spin_us"], rt_applied=r["rt_applied"], rt_failed=r["rt_failed"])

    def ct_round() -> None:
        nonlocal ct_error
        if cmd is None or ct_error is not None:
            return
        try:
            ct.add(run_cyclictest(cmd, chunk))
        except RuntimeError as exc:
            ct_error = str(exc)

    for i in range(rounds):
        first, second = (ours_round, ct_round) if i % 2 == 0 else (ct_round, ours_round)
        first()
        second()
    ours.update(wake_latency_us=wake.summary(), sleep_overshoot_us=over.summary(), compute_us=comp.summary())
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "rate_hz": rate, "period_us": period_us,
                           "priority": priority, "cpu": cpu, "rtctl": ours}
    if cyclictest:
        if ct_error is None:
            out["cyclictest"] = {"available": True, "command": " ".join(cmd or []), "latency_us": ct.summary()}
            out["p99_not_worse_than_cyclictest"] = bool(
                ours["wake_latency_us"]["p99"] <= out["cyclictest"]["latency_us"]["p99"])
        else:
            out["cyclictest"] = {"available": False, "error": ct_error}
    out["zero_deadline_misses"] = ours["deadline_misses"] == 0
    return out


def _fmt(v: Any) -> str:
    return f"{v:9.1f}" if isinstance(v, float) and math.isfinite(v) else f"{str(v):>9s}"


def report(res: dict[str, Any]) -> str:
    lines = [f"latency at {res['rate_hz']:g} Hz ({res['period_us']} us), {res['seconds']:g} s each in "
             f"{res['rounds']} alternating rounds, SCHED_FIFO priority {res['priority']}, "
             f"cpu {res['cpu'] if res['cpu'] is not None else 'any'}",
             f"{'us':24s}{'p50':>9s}{'p99':>9s}{'p99.9':>9s}{'max':>9s}{'count':>9s}"]
    r = res["rtctl"]
    rows = [("rtctl wake latency", r["wake_latency_us"]), ("rtctl sleep overshoot", r["sleep_overshoot_us"]),
            ("rtctl compute", r["compute_us"])]
    ct = res.get("cyclictest")
    if ct is not None and ct.get("available"):
        rows.append(("cyclictest", ct["latency_us"]))
    for name, s in rows:
        lines.append(f"{name:24s}" + "".join(_fmt(float(s.get(k))) for k in ("p50", "p99", "p99.9", "max"))
                     + f"{s.get('count', 0):9d}")
    lines.append(f"rtctl deadline misses: {r['deadline_misses']} in {r['cycles']} cycles "
                 f"(spin {r.get('spin_us', math.nan):g} us); dropped records: {r['dropped_records']}")
    for msg in r.get("rt_failed", []):
        lines.append(f"rtctl: {msg}")
    for msg in r["faults"]:
        lines.append(f"rtctl: a run latched a fault: {msg}")
    if ct is not None and not ct.get("available"):
        lines.append(f"cyclictest: {ct.get('error')}")
    if "p99_not_worse_than_cyclictest" in res:
        lines.append(f"target: p99 no worse than cyclictest's: {'yes' if res['p99_not_worse_than_cyclictest'] else 'NO'}"
                     f"; zero deadline misses: {'yes' if res['zero_deadline_misses'] else 'NO'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.latency", description=first_line(__doc__))
    p.add_argument("--seconds", type=float, default=60.0, help="of each (default 60)")
    p.add_argument("--rounds", type=int, default=6, help="alternating rounds the time is split into")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority for both (0: none)")
    p.add_argument("--cpu", type=int, help="pin both to this CPU")
    p.add_argument("--spin-us", type=float, help="the loop's spin margin (default: the config's)")
    p.add_argument("--config", help="config YAML (default: configs/testbed.yaml)")
    p.add_argument("--controller", default="pid")
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = p.parse_args(argv)
    import logging

    from rtctl.daemon.control_socket import encode

    logging.basicConfig(stream=sys.stderr, level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    res = bench_latency(args.seconds, priority=args.priority, cpu=args.cpu, spin_us=args.spin_us,
                        config_path=args.config, controller=args.controller,
                        cyclictest=not args.no_cyclictest, rounds=args.rounds)
    print(encode(res).decode().strip() if args.json else report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
