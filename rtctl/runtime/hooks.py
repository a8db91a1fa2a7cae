"""The shapes of the loop's safety hooks, and the one check every loop runs.

rtctl/runtime/safety.py's SafetyMonitor fits them; a loop given no checks runs DEFAULT_CHECKS.
"""

from __future__ import annotations

from collections.abc import Callable

from rtctl.core.fault import FEEDBACK, Cause
from rtctl.drivers.base import Feedback

# A feedback check, called with (feedback, loop time t_s, current applied since the last read):
# None when the feedback is acceptable, else the fault's Cause.
Check = Callable[[Feedback, float, float], "Cause | None"]
# A timing check, called every cycle with the periods that cycle missed (0 when on time) and the
# current held over them (the last one written).
TimingCheck = Callable[[int, float], "Cause | None"]


def finite_position(fb: Feedback, t_s: float, u_last_a: float) -> Cause | None:
    """The encoder position must be a finite number."""
    y = fb.position_m
    return None if y - y == 0.0 else Cause(FEEDBACK, f"no valid encoder position ({y})")


DEFAULT_CHECKS: tuple[Check, ...] = (finite_position,)
