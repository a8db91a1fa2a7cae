"""Clocks the control loop runs on: simulated (steps) or monotonic wall time (sleeps)."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Absolute-deadline scheduling. Times are seconds on the clock's own time base."""

    @abstractmethod
    def now(self) -> float:
        """Current time on this clock."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or as soon as possible after) `deadline_s`; never before it."""


class SimClock(Clock):
    """Simulated time: sleeping jumps to the deadline, so a run is deterministic and fast."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = start_s

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self._t:
            self._t = deadline_s


class MonotonicClock(Clock):
    """time.monotonic: sleep to shortly before the deadline, then spin for the rest.

    Sleeping the whole way costs the scheduler's wake-up latency; spinning the whole way
    burns a core and is throttled under SCHED_FIFO. `spin_s` is the bounded spin.
    """

    def __init__(self, spin_s: float = 200e-6) -> None:
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        remaining = deadline_s - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.monotonic() < deadline_s:
            pass
