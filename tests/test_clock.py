"""Clocks (sleep-then-spin to absolute deadlines) and the timing histogram."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.runtime.clock import (MonotonicClock, SimClock, TimingHistogram, percentile_from_counts,
                         percentiles_from_counts)


class FakeTime:
    """A time source whose sleep() overshoots by `late_s`; every now() advances by `tick_s`."""

    def __init__(self, late_s: float = 0.0, tick_s: float = 1e-6) -> None:
        self.t = 100.0
        self.late_s = late_s
        self.tick_s = tick_s
        self.sleeps: list[float] = []
        self.spins = 0

    def now(self) -> float:
        self.t += self.tick_s
        self.spins += 1
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0.0
        self.sleeps.append(s)
        self.t += s + self.late_s


def test_sim_clock_jumps_to_the_deadline_and_never_back():
    c = SimClock(1.0)
    assert c.sleep_until(2.5) == 2.5 and c.now() == 2.5
    assert c.sleep_until(2.0) == 2.5  # a past deadline returns at once
    assert c.realtime is False and MonotonicClock().realtime is True


def test_monotonic_sleeps_to_the_spin_margin_then_spins_to_the_deadline():
    ft = FakeTime()
    c = MonotonicClock(spin_s=200e-6, now=ft.now, sleep=ft.sleep)
    deadline = ft.t + 1e-3
    woke = c.sleep_until(deadline)
    assert len(ft.sleeps) == 1 and ft.sleeps[0] == pytest.approx(800e-6, abs=5e-6)
    assert woke >= deadline and woke - deadline <= 2e-6  # spun to the deadline, not beyond
    assert c.sleep_overshoot_s == pytest.approx(1e-6, abs=1e-6)
    assert ft.spins > 100  # the last ~200 us were spent spinning (1 us per now())


def test_monotonic_late_wakeup_is_reported_and_not_spun():
    ft = FakeTime(late_s=500e-6)
    c = MonotonicClock(spin_s=200e-6, now=ft.now, sleep=ft.sleep)
    deadline = ft.t + 1e-3
    woke = c.sleep_until(deadline)
    assert c.sleep_overshoot_s == pytest.approx(500e-6, abs=3e-6)
    assert woke == pytest.approx(deadline + 300e-6, abs=3e-6)  # late by what the margin did not absorb


def test_monotonic_within_the_margin_only_spins():
    ft = FakeTime()
    c = MonotonicClock(spin_s=200e-6, now=ft.now, sleep=ft.sleep)
    deadline = ft.t + 50e-6
    woke = c.sleep_until(deadline)
    assert ft.sleeps == [] and woke >= deadline and math.isnan(c.sleep_overshoot_s)
    with pytest.raises(ValueError):
        MonotonicClock(spin_s=-1e-6)


def test_real_monotonic_clock_never_returns_early():
    c = MonotonicClock(spin_s=100e-6)
    for _ in range(5):
        deadline = c.now() + 300e-6
        assert c.sleep_until(deadline) >= deadline
        assert c.now() >= deadline


def test_histogram_percentiles_match_numpy_within_one_bin():
    rng = np.random.default_rng(3)
    x = rng.gamma(2.0, 20e-6, size=20000)
    h = TimingHistogram(max_s=0.01, resolution_s=1e-6)
    for v in x:
        h.add(float(v))
    assert h.count == len(x) and h.max_s == pytest.approx(x.max())
    for q in (0.5, 0.99, 0.999):
        ref = np.quantile(x, q)
        assert ref - 1e-6 - 1e-12 <= h.percentile(q) <= ref + 1e-12  # lower edge of the value's bin
    s = h.summary_us()
    assert set(s) == {"p50", "p99", "p99.9", "max", "count"} and s["count"] == len(x)


def test_histogram_overflow_negative_and_nan():
    h = TimingHistogram(max_s=100e-6, resolution_s=1e-6)
    h.add(-5e-6)           # counts as 0
    h.add(math.nan)        # ignored
    h.add(3e-3)            # overflow: reported as the exact max
    assert h.count == 2 and h.overflows == 1
    assert h.percentile(0.5) == 0.0 and h.percentile(1.0) == pytest.approx(3e-3)
    h.reset()
    assert h.count == 0 and math.isnan(h.percentile(0.5)) and math.isnan(h.summary_us()["max"])


def test_percentile_from_counts_convention():
    counts = np.array([0, 10, 0, 89, 0, 1, 0])  # bins 0..5 us, last: overflow (empty)
    assert percentile_from_counts(counts, 0.1, 1e-6) == pytest.approx(1e-6)
    assert percentile_from_counts(counts, 0.5, 1e-6) == pytest.approx(3e-6)
    assert percentile_from_counts(counts, 1.0, 1e-6) == pytest.approx(5e-6)
    with pytest.raises(ValueError):
        percentile_from_counts(counts, 0.0, 1e-6)


class FakeLoop:
    def __init__(self, clock, running=True):
        self.clock = clock
        self.running = running
        self.period_s = 1e-3
        self.sleep_deadline_s = 0.0


def test_slack_gate_waits_for_the_loops_sleep():
    import time

    from rtctl.runtime.slack_gate import SlackGate

    assert SlackGate(FakeLoop(SimClock())).wait(1.0) is None           # simulated time: never waits
    loop = FakeLoop(MonotonicClock(spin_s=200e-6))
    loop.sleep_deadline_s = time.monotonic() + 0.5                     # asleep for another 0.5 s
    t = time.monotonic()
    SlackGate(loop).wait(1e-3)
    assert time.monotonic() - t < 0.4                                  # room enough: at once
    loop.sleep_deadline_s = 0.0                                        # computing, forever
    t = time.monotonic()
    SlackGate(loop, max_wait_s=0.05).wait(1e-3)
    assert 0.05 <= time.monotonic() - t < 0.5                          # waited, then gave up
    loop.running = False
    SlackGate(loop, max_wait_s=10.0).wait(1e-3)                        # a stopped loop: at once


def test_percentiles_from_occupied_bins_equal_the_full_cumulative_sum():
    """The summary sums only the occupied bins; the result is the full cumsum's, overflow bin included."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        counts = np.zeros(2001, dtype=np.int64)
        idx = rng.integers(0, 2001, size=rng.integers(1, 40))
        counts[idx] = rng.integers(1, 50, size=len(idx))
        qs = (0.001, 0.5, 0.99, 0.999, 1.0)
        cum = np.cumsum(counts)
        full = [7.5 if (i := int(np.searchsorted(cum, q * cum[-1], side="left"))) >= 2000 else i * 1e-6
                for q in qs]
        assert percentiles_from_counts(counts, qs, 1e-6, 7.5) == full
    assert all(math.isnan(x) for x in percentiles_from_counts(np.zeros(10, dtype=np.int64), (0.5,), 1e-6))
