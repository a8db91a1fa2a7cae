"""Can this host hold the loop's rate? Its wake-up latency at the configured rate and
priority, judged against the loop's motion budget (docs/commissioning.md, "Real-time").

The loop sleeps to each deadline with the daemon's clock (rtctl.runtime.clock.MonotonicClock:
sleep, then spin the last `daemon.spin_s`); a wake-up L late leaves it blind for L + T (its
newest sample is a period old). The input checks allow a blind time t_b(u) =
max(host_stall, min(budget / v_b(u), watchdog)) (rtctl/runtime/bounds.py, docs/safety.md):
PASS when the worst L + T is within t_b at the current limit (the loop rides through at any
current), MARGINAL when within t_b at rest (a late wake-up at high current can trip the
overrun check), FAIL beyond. cyclictest, where installed, runs beside with the same period
and priority for the kernel's own figure.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import asdict, dataclass

from rtctl.core.units import MS

CYCLICTEST_MAX_US = 20000


@dataclass(frozen=True, slots=True)
class Verdict:
    verdict: str                # PASS, MARGINAL or FAIL
    rate_hz: float
    priority: int               # SCHED_FIFO priority applied (0: none)
    wakeups: int
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    blind_at_limit_ms: float    # t_b at the current limit
    blind_at_rest_ms: float     # t_b at rest
    cyclictest_max_us: float | None
    cyclictest_p99_us: float | None
    histogram: dict[str, int]   # wake-ups by lateness: < T/10, < T, within t_b - T at the limit, at rest, beyond

    def line(self) -> str:
        ct = ("" if self.cyclictest_max_us is None else
              f"; cyclictest p99 {self.cyclictest_p99_us:.0f} us, max {self.cyclictest_max_us:.0f} us")
        bands = ", ".join(f"{k}: {v}" for k, v in self.histogram.items())
        return (f"{self.verdict}: {self.wakeups} wake-ups at {self.rate_hz:g} Hz, SCHED_FIFO {self.priority or 'off'}: "
                f"late p50 {self.p50_us:.0f} / p99 {self.p99_us:.0f} / p99.9 {self.p999_us:.0f} / max "
                f"{self.max_us:.0f} us; a wake-up may be late by t_b - T = {self.blind_at_limit_ms:.1f} ms at the "
                f"current limit, {self.blind_at_rest_ms:.1f} ms at rest{ct}; late {bands}")

    def as_dict(self) -> dict:
        return asdict(self)


def measure(config, seconds: float) -> Verdict:
    """Sleep to `seconds` x rate deadlines as the loop does, with the daemon's real-time settings."""
    from rtctl.runtime import rt_os
    from rtctl.runtime.bounds import SafetyBounds
    from rtctl.runtime.clock import MonotonicClock, TimingHistogram

    period = config.loop.period_s
    state = rt_os.apply(config.daemon.rt, label="commission realtime")
    priority = config.daemon.rt.sched_fifo_priority if not state.failed else 0
    cyclic = _cyclictest(seconds, period, priority)   # before ours: the two must not share the CPU at once
    clock = MonotonicClock(config.daemon.spin_s)
    hist = TimingHistogram()
    n = max(1, round(seconds / period))
    deadline = clock.now()
    for _ in range(n):
        deadline += period
        t = clock.sleep_until(deadline)
        hist.add(max(0.0, t - deadline))
        if t - deadline > period:            # skip ahead as the loop does: a late cycle is not a burst
            deadline = t
    s = hist.summary_us()
    bounds = SafetyBounds.from_config(config, period)
    null = bounds.null_a
    t_lim = bounds.blind_limit_s(null + config.limits.current_limit_a)
    t_rest = bounds.blind_limit_s(null)
    worst = s["max"] * 1e-6 + period
    verdict = "PASS" if worst <= t_lim else "MARGINAL" if worst <= t_rest else "FAIL"
    edges = {"T/10": 0.1 * period, "T": period, "t_b(limit) - T": t_lim - period, "t_b(rest) - T": t_rest - period}
    return Verdict(verdict, config.loop.rate_hz, priority, int(s["count"]), s["p50"], s["p99"], s["p99.9"],
                   s["max"], (t_lim - period) / MS, (t_rest - period) / MS, *cyclic, _buckets(hist, edges))


def _buckets(hist, edges: dict[str, float]) -> dict[str, int]:
    """Wake-ups per lateness band up to each named edge (in order), and beyond the last."""
    counts = hist.counts()
    out, lo = {}, 0
    for name, e in edges.items():
        hi = max(lo, min(len(counts), int(e / hist.resolution_s)))
        out[f"<= {name} ({e * 1e6:.0f} us)"] = int(counts[lo:hi].sum())
        lo = hi
    out["beyond"] = int(counts[lo:].sum())
    return out


def _cyclictest(seconds: float, period_s: float, priority: int) -> tuple[float | None, float | None]:
    """(max, p99) in us of cyclictest's one thread at this period and priority; None without it."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None, None
    loops = max(1, round(seconds / period_s))
    cmd = [exe, "-m", "-q", "-t", "1", "-i", str(round(period_s * 1e6)), "-l", str(loops),
           "-h", str(CYCLICTEST_MAX_US)] + (["-p", str(priority)] if priority else [])
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 10).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None, None
    hist = [tuple(map(int, m.groups())) for m in re.finditer(r"^(\d+)\s+(\d+)\s*$", out, re.M)]
    mx = re.search(r"# Max Latencies:\s*(\d+)", out)
    total = sum(c for _, c in hist)
    if not hist or mx is None or total == 0:
        return None, None
    acc = 0
    p99 = float(hist[-1][0])
    for us, c in hist:
        acc += c
        if acc >= 0.99 * total:
            p99 = float(us)
            break
    return float(mx.group(1)), p99

