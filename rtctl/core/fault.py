"""The one fault record of the runtime, and the one spelling of each fault code.

A fault is latched by the supervisor (rtctl/runtime/supervisor.py) and kept there as a `Fault`:
the loop's result and the daemon's status read that record, nothing copies it. Its cause
text starts with its code for the faults of a check hook (`"<code>: <detail>"`, e.g.
`"stale: stale feedback: no new frame for 3.01 ms (limit 3 ms)"`); the supervisor writes
the causes of controller failures and runaways itself.
"""

from __future__ import annotations

from dataclasses import dataclass

OK = "ok"                       # no fault (what a check returns while the feedback is fine)

# Found by the safety input checks (rtctl.runtime.safety.InputChecks) on a feedback sample.
STALE_AGE = "stale"             # no new feedback frame for more than stale_periods
STALE_SEQ = "stale-seq"         # frames keep arriving with the same sequence number
NON_FINITE = "non-finite"       # position is NaN or infinite
OUT_OF_RANGE = "out-of-range"   # position outside the stroke (plus margin): impossible
JUMP = "jump"                   # position moved further than the rated flow allows
FROZEN = "frozen"               # the command demands motion and the encoder does not move
DEVICE_FAULT = "device-fault"   # the DSP reports a fault bit
HEARTBEAT = "heartbeat"         # no DSP heartbeat within heartbeat_timeout
# Found by the safety timing check.
OVERRUN = "overrun"             # a burst of missed control periods
# Found by the loop and the supervisor.
FEEDBACK = "feedback"           # a feedback check other than the safety ones (rtctl.runtime.loop.finite_position)
TIMING = "timing"               # a timing check other than the safety one
LINK = "link"                   # the driver raised (EIO, device gone, bus off)
CONTROLLER = "controller"       # the controller raised or returned a non-finite current, no fallback
RUNAWAY = "runaway"             # the controller ran away (rtctl.runtime.runaway.RunawayMonitor), no fallback

CODES: frozenset[str] = frozenset((STALE_AGE, STALE_SEQ, NON_FINITE, OUT_OF_RANGE, JUMP, FROZEN,
                                   DEVICE_FAULT, HEARTBEAT, OVERRUN, FEEDBACK, TIMING, LINK,
                                   CONTROLLER, RUNAWAY))


@dataclass(frozen=True, slots=True)
class Fault:
    """A latched fault: its code, its one-line cause, the loop cycle and loop time (s) it latched at."""

    code: str
    cause: str
    cycle: int
    t_s: float


def code_of(cause: str, default: str) -> str:
    """The code a hook's cause names (`"<code>: ..."`), else `default` (built on the fault path only)."""
    head = cause.partition(":")[0]
    return head if head in CODES else default
