"""The one fault record of the runtime, and the one spelling of each fault code.

A fault is data from the check that finds it to the log, the socket and the exit code: a
check returns a `Cause` (a code of the table below and a one-line detail), the supervisor
latches it as a `Fault` (the cause, stamped with the cycle and loop time), and everything
downstream reads the code field; no text is parsed back. `str()` of either is the one-line
message `"<code>: <detail>"`, e.g. `"stale: stale feedback: no new frame for 3.01 ms (limit 3 ms)"`.
"""

from __future__ import annotations

from dataclasses import dataclass

OK = "ok"                       # no fault (what a check returns while the feedback is fine)

# Found by the safety input checks (rtctl.runtime.safety.InputChecks) on a feedback sample.
STALE_AGE = "stale"             # no new feedback frame for longer than the held current's drift budget allows
STALE_SEQ = "stale-seq"         # frames keep arriving with the same sequence number, as long
NON_FINITE = "non-finite"       # position is NaN or infinite
OUT_OF_RANGE = "out-of-range"   # position outside the stroke (plus margin): impossible
JUMP = "jump"                   # position moved further than the valve and the oil's compliance allow
CLOCK = "clock"                 # device time stood still or ran further than the host's clock explains
FROZEN = "frozen"               # the current has guaranteed motion and the encoder does not move
DEVICE_FAULT = "device-fault"   # the DSP reports a fault bit
HEARTBEAT = "heartbeat"         # no DSP heartbeat within heartbeat_timeout
# Found by the safety timing check.
OVERRUN = "overrun"             # a burst of missed control periods
# Found by the loop and the supervisor.
FEEDBACK = "feedback"           # a feedback check other than the safety ones (rtctl.runtime.hooks.finite_position)
LINK = "link"                   # the driver raised (EIO, device gone, bus off)
CONTROLLER = "controller"       # the controller raised or returned a non-finite current, no fallback
RUNAWAY = "runaway"             # the controller ran away (rtctl.runtime.runaway.RunawayMonitor), no fallback

CODES: frozenset[str] = frozenset((STALE_AGE, STALE_SEQ, NON_FINITE, OUT_OF_RANGE, JUMP, CLOCK, FROZEN,
                                   DEVICE_FAULT, HEARTBEAT, OVERRUN, FEEDBACK, LINK,
                                   CONTROLLER, RUNAWAY))


@dataclass(frozen=True, slots=True)
class Cause:
    """What a check found: a code of CODES and its one-line detail (built on the fault path only)."""

    code: str
    detail: str

    def __str__(self) -> str:
        return f"{self.code}: {self.detail}"


@dataclass(frozen=True, slots=True)
class Fault:
    """A latched fault: its cause and the loop cycle and loop time (s) it latched at."""

    cause: Cause
    cycle: int
    t_s: float

    @property
    def code(self) -> str:
        return self.cause.code

    @property
    def message(self) -> str:
        """The one-line message, `"<code>: <detail>"`."""
        return str(self.cause)

    def __str__(self) -> str:
        return str(self.cause)

    def as_dict(self) -> dict[str, object]:
        """JSON-able, for the status reply and the HIL summary."""
        return {"code": self.cause.code, "detail": self.cause.detail, "cycle": self.cycle, "t_s": self.t_s}
