"""The control thread's rate and duty-cycle budget: a token bucket (rtctl/daemon/control_socket.py)."""

from __future__ import annotations

import time
from collections.abc import Callable


class TokenBucket:
    """`rate` tokens a second, at most `burst` held; `take` spends whole tokens, `charge`
    spends a measured amount and may leave the bucket in debt (`debt_s` says how long the
    refill takes to pay it off)."""

    def __init__(self, rate: float, burst: float, *, now: Callable[[], float] = time.monotonic) -> None:
        if not (rate > 0.0 and burst > 0.0):
            raise ValueError("need rate > 0 and burst > 0")
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self._now = now
        self._t = now()

    def _refill(self) -> None:
        t = self._now()
        self.tokens = min(self.burst, self.tokens + (t - self._t) * self.rate)
        self._t = t

    def take(self, n: float = 1.0) -> bool:
        """Spend `n` tokens if they are there."""
        self._refill()
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False

    def charge(self, amount: float) -> None:
        """Spend `amount` whether or not it is there."""
        self._refill()
        self.tokens -= amount

    def debt_s(self) -> float:
        """Seconds until the bucket is out of debt (0 when it is not in debt)."""
        self._refill()
        return -self.tokens / self.rate if self.tokens < 0.0 else 0.0
