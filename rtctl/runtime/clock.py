"""Clocks the control loop runs on (simulated steps or monotonic wall time), and timing histograms."""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from array import array
from collections.abc import Callable

import numpy as np


class Clock(ABC):
    """Absolute-deadline scheduling. Times are seconds on the clock's own time base."""

    realtime: bool = False  # True when deadlines are wall-clock instants other threads share
    spin_s: float = 0.0     # the busy-wait before each deadline (other threads get none of it)
    sleep_overshoot_s: float = math.nan   # how late the OS ended the last sleep; NaN: not known

    @abstractmethod
    def now(self) -> float:
        """Current time on this clock."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> float:
        """Return at (or as soon as possible after) `deadline_s`, never before it, with the
        clock time at which it returned (the wake-up instant)."""


class SimClock(Clock):
    """Simulated time: sleeping jumps to the deadline, so a run is deterministic and fast."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = start_s

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline_s: float) -> float:
        if deadline_s > self._t:
            self._t = deadline_s
        return self._t


class MonotonicClock(Clock):
    """CLOCK_MONOTONIC: sleep to `spin_s` before the deadline, then spin for the rest.

    Sleeping the whole way costs the scheduler's wake-up latency; spinning the whole way
    burns a core and is throttled under SCHED_FIFO. `spin_s` bounds the spin (it is
    also the margin that absorbs a late wake-up or a wait for the interpreter lock).
    `time.sleep` is clock_nanosleep on CLOCK_MONOTONIC in CPython >= 3.11.
    `sleep_overshoot_s` is how late the last sleep returned (the raw OS wake-up
    latency, what cyclictest measures), NaN when the cycle left no time to sleep.
    """

    realtime = True

    def __init__(self, spin_s: float = 200e-6, *, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not spin_s >= 0.0:
            raise ValueError("spin_s must be >= 0")
        self.spin_s = spin_s
        self.sleep_overshoot_s = math.nan
        self._now = now
        self._sleep = sleep

    def now(self) -> float:
        return self._now()

    def sleep_until(self, deadline_s: float) -> float:
        now = self._now
        wake = deadline_s - self.spin_s
        t = now()
        if wake - t > 0.0:
            self._sleep(wake - t)
            t = now()
            self.sleep_overshoot_s = t - wake
        else:
            self.sleep_overshoot_s = math.nan
        while t < deadline_s:
            t = now()
        return t


class TimingHistogram:
    """Durations in fixed bins (1 us by default) with an overflow bin, the exact max and a count.

    `add` is cheap enough for every cycle and allocates nothing; percentiles are read
    from another thread (a count may be off by one while the loop writes).
    Percentiles follow cyclictest's convention: a value is reported as its bin's lower
    edge (truncated to the resolution); one in the overflow bin as the exact max.
    """

    def __init__(self, max_s: float = 0.02, resolution_s: float = 1e-6) -> None:
        if not (resolution_s > 0.0 and max_s > resolution_s):
            raise ValueError("need max_s > resolution_s > 0")
        self.resolution_s = resolution_s
        self.n_bins = int(math.ceil(max_s / resolution_s))
        self._inv = 1.0 / resolution_s
        self._bins = array("q", bytes(8 * (self.n_bins + 1)))  # last bin: overflow
        self.count = 0
        self.max_s = 0.0

    def reset(self) -> None:
        for i in range(len(self._bins)):
            self._bins[i] = 0
        self.count = 0
        self.max_s = 0.0

    def add(self, x_s: float) -> None:
        """Count one duration (negative values count as 0, NaN is ignored)."""
        if x_s != x_s:
            return
        i = int(x_s * self._inv) if x_s > 0.0 else 0
        if i > self.n_bins:
            i = self.n_bins
        self._bins[i] += 1
        self.count += 1
        if x_s > self.max_s:
            self.max_s = x_s

    @property
    def overflows(self) -> int:
        return self._bins[self.n_bins]

    def counts(self) -> np.ndarray:
        """A copy of the bins (the last one is the overflow bin)."""
        return np.array(self._bins, dtype=np.int64)

    def percentile(self, q: float) -> float:
        """The q-quantile (0 < q <= 1) in seconds; NaN when empty."""
        return percentile_from_counts(self.counts(), q, self.resolution_s, self.max_s)

    def summary_us(self) -> dict[str, float]:
        """p50/p99/p99.9/max in microseconds, and the count (for status and benchmarks)."""
        c = self.counts()
        qs = percentiles_from_counts(c, (0.5, 0.99, 0.999), self.resolution_s, self.max_s)
        out = {name: round(x * 1e6, 3) for name, x in zip(("p50", "p99", "p99.9"), qs)}
        out["max"] = round(self.max_s * 1e6, 3) if self.count else math.nan
        out["count"] = int(c.sum())
        return out


def percentile_from_counts(counts: np.ndarray, q: float, resolution_s: float,
                           max_s: float = math.nan) -> float:
    """Quantile of a histogram whose bin i holds values in [i, i+1) x resolution; the last bin
    is the overflow bin, reported as `max_s`."""
    return percentiles_from_counts(counts, (q,), resolution_s, max_s)[0]


def percentiles_from_counts(counts: np.ndarray, qs: tuple[float, ...], resolution_s: float,
                            max_s: float = math.nan) -> list[float]:
    """`percentile_from_counts` for several quantiles at once. Only the occupied bins are
    summed: a loop's histogram has ~20k bins and a few hundred occupied, and `status` reads
    two of them in the control thread, holding the interpreter lock the loop needs."""
    if not all(0.0 < q <= 1.0 for q in qs):
        raise ValueError("q must be in (0, 1]")
    occupied = np.flatnonzero(counts)
    cum = np.cumsum(counts[occupied])
    total = int(cum[-1]) if len(cum) else 0
    if total == 0:
        return [math.nan] * len(qs)
    last = len(counts) - 1
    out = []
    for q in qs:
        i = int(occupied[np.searchsorted(cum, q * total, side="left")])
        out.append(max_s if i >= last else i * resolution_s)
    return out
