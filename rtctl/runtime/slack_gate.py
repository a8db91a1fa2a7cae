"""Lets a non-real-time thread (the control socket's) run its bursts while the loop sleeps."""

from __future__ import annotations

import time

from rtctl.runtime.loop import ControlLoop


class SlackGate:
    """Lets a non-real-time thread run a short burst while the loop sleeps.

    A Python thread that holds the interpreter lock when the loop wakes delays it.
    `wait(budget_s)` returns when the loop has just gone to sleep with at least
    `budget_s` before its sleep ends (the spin margin is not counted as free), or at
    once when the loop is not running on a wall clock, or after `max_wait_s` (a
    starving helper must still make progress).
    """

    def __init__(self, loop: ControlLoop, *, max_wait_s: float = 0.05) -> None:
        self.loop = loop
        self.max_wait_s = max_wait_s

    def wait(self, budget_s: float) -> None:
        loop = self.loop
        clock = loop.clock
        if not clock.realtime:
            return
        spin = clock.spin_s
        give_up = time.monotonic() + self.max_wait_s
        while loop.running:
            now = time.monotonic()
            deadline = loop.sleep_deadline_s
            if deadline > 0.0 and deadline - spin - now >= budget_s:
                return
            if now >= give_up:
                return
            # Busy, or too little time left: look again just after the next cycle should be done.
            nap = deadline - now + 0.2 * loop.period_s if deadline > 0.0 else 0.1 * loop.period_s
            time.sleep(min(max(nap, 20e-6), give_up - now))
