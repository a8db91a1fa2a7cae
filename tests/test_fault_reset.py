"""A reset while the cause of the fault is still there is refused (issue 11, row 2).

The supervisor counts the cycles in a row whose feedback passed every check; a reset is
committed only after `reset_healthy_cycles` of them (the daemon sets it from
`daemon.reset_healthy_ms`). Before that no enable frame leaves the host.
"""

from __future__ import annotations

from conftest import shipped_config
from rtctl.core.fault import FEEDBACK, Cause
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime.supervisor import ARMED, FAULT, RUNNING
from tests.test_supervisor import DT, _loop, _rows

HEALTHY = 50


class Intermittent:
    """A feedback check that objects on every other cycle in [start, end): a DSP sending NaN
    now and then, with good samples between."""

    def __init__(self, start: int, end: int) -> None:
        self.start, self.end = start, end
        self.actions: dict[int, object] = {}

    def __call__(self, fb, t_s: float, u_last_a: float):
        k = int(round(t_s / DT))
        action = self.actions.get(k)
        if action is not None:
            action()
        if self.start <= k < self.end and k % 2 == 0:
            return Cause(FEEDBACK, "injected bad sample")
        return None


def test_reset_is_refused_until_the_feedback_has_been_healthy_long_enough():
    safe = shipped_config().limits.safe_current_a
    check = Intermittent(20, 200)
    loop, sup, drv, ring = _loop(checks=(check,))
    sup.reset_healthy_cycles = HEALTHY
    got: dict = {}
    check.actions = {
        101: lambda: got.setdefault("during", sup.request_reset(ReferenceProgram(None, 0.05))),  # a good sample
        220: lambda: got.setdefault("early", sup.request_reset(ReferenceProgram(None, 0.05))),   # 20 clean cycles
        260: lambda: got.setdefault("after", sup.request_reset(ReferenceProgram(None, 0.05))),   # 60 clean cycles
    }
    loop.run(0.4)
    state = _rows(ring)["state_id"]
    assert "healthy" in got["during"].error and "healthy" in got["early"].error
    assert got["after"].error is None and got["after"].cycle == 260
    assert (state[20:260] == FAULT).all()
    # no enable frame between the fault and the accepted reset
    assert all(w == (safe, False) for w in drv.writes[20:260])
    assert state[260] == ARMED and (state[261:400] == RUNNING).all() and drv.writes[261][1] is True
