"""The device's clock against the host's, the checks on held cycles, and a reset refused while
its cause persists: rows 6-8 of the issue's list (tests/test_safety_physics.py has 1-5).

A device time that stands still while the sequence number advances, or that runs further than
the host's clock explains (a step back of one tick, which the host unwraps as +0.655 s), is a
`clock` fault: taken at once, the valve safe. The serial and CAN (slcan) drivers share the
host's unwrapping (drivers/backends/host_protocol.py); the loop-level tests run the loopback
plant behind a driver that spoils its device time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import build_controller, shipped_config
from rtctl.config import parse_config
from rtctl.core.schema import load_yaml
from rtctl.drivers.backends.can_driver import CanDriver
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.drivers.backends.serial_driver import SerialDriver
from rtctl.drivers.base import Feedback
from rtctl.drivers.wire.protocol import CMD_FEEDBACK, FEEDBACK
from rtctl.hil.plant.faults import parse_faults
from rtctl.reference import MinSnapStep
from rtctl.runtime.clock import SimClock
from rtctl.runtime.hooks import finite_position
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.runtime.safety import SafetyMonitor
from rtctl.runtime.supervisor import FAULT, Supervisor

DT = 1e-3
TICK = 1e-5                    # the feedback's time field: 10 us ticks, 16 bits
WRAP = 65536 * TICK
STEP = (0.01875, 0.05625, 0.2, 0.55)   # the step scenario's min-snap move


def _frame(counts: int, seq: int, t_raw: int) -> bytes:
    return FEEDBACK.encode(position=counts, seq=seq & 0xFF, time=(t_raw % 65536) * TICK)


@pytest.mark.parametrize("make", [lambda: SerialDriver("loop://", resolution_mm=0.01, handshake=False),
                                  lambda: CanDriver("slcan", "/dev/null", resolution_mm=0.01, handshake=False)],
                         ids=["serial", "slcan"])
@pytest.mark.parametrize("spoil, code", [("none", None), ("wrap", None), ("freeze", "clock"), ("back", "clock")])
def test_the_hosts_drivers_unwrap_time_and_the_checks_judge_it(make, spoil, code):
    """Frames 1 ms apart, then at frame 10: the field wraps (handled), stands still while the
    sequence number and the position advance, or steps back a tick with a 4 mm offset (read
    by the host as +0.655 s, which made the old jump allowance 207 mm)."""
    cfg = shipped_config()
    drv = make()
    mon = SafetyMonitor(cfg, DT)
    t0 = 65536 - 1000 if spoil == "wrap" else 0
    got = []
    for k in range(12):
        t_raw, counts = t0 + 100 * k, 3000 + k
        if k >= 10 and spoil == "freeze":
            t_raw = t0 + 900
        elif k >= 10 and spoil == "back":
            t_raw, counts = t0 + 900 - (k - 9), counts + 400
        drv._on_message(CMD_FEEDBACK, _frame(counts, k, t_raw), k * DT)
        fb = drv.feedback
        fb.age_s = 0.0
        cause = mon(fb, k * DT, 0.0)
        got.append(cause.code if cause is not None else None)
        if k == 10 and spoil == "back":
            assert fb.device_time_s - 0.009 == pytest.approx(WRAP - TICK)   # the host's reading
            assert "device time advanced 655.4 ms, the host's clock explains 5 ms" in cause.detail
    assert got[:10] == [None] * 10 and got[10] == code, got


class SpoiltClock(LoopbackDriver):
    """The loopback plant with its device time spoilt from `AT_S` on: frozen (the sequence number
    and the position advance), or stepping back one tick per frame as the host reads it (each
    frame +0.655 s) with the reading 4 mm off."""

    MODE = "freeze"
    AT_S = 0.3

    def read(self) -> Feedback:
        fb = super().read()
        at, k = round(self.AT_S / self.period_s), self.cycle
        if k >= at:
            if self.MODE == "freeze":
                fb.device_time_s = at * self.period_s
            else:
                fb.device_time_s = at * self.period_s + (k - at + 1) * (WRAP - TICK)
                fb.position_m = self.plant.x_m + 0.004
        return fb


def _spoilt_run(monkeypatch, mode: str, duration_s: float = 2.0):
    """run_hil of the step scenario (PID), the loopback driver's device time spoilt at 0.3 s."""
    import rtctl.studies.hil_run as session
    from rtctl.reference.scenario import load_scenario

    monkeypatch.setattr(SpoiltClock, "MODE", mode)
    monkeypatch.setattr(session, "LoopbackDriver", SpoiltClock)
    cfg = shipped_config()
    return session.run_hil(cfg, load_scenario("step", cfg.plant.stroke_m), "pid", duration_s=duration_s)


@pytest.mark.parametrize("mode", ["freeze", "back"])
def test_a_device_clock_the_host_cannot_explain_is_taken_safely(monkeypatch, mode):
    """Rows 6 and 7: the time field frozen mid-move (the host held its command for 1.7 s and
    the piston ran 34.9 -> 1.41 mm), or stepping back every frame with the reading 4 mm off
    (the jump check passed every frame): a clock fault at the first such frame."""
    run = _spoilt_run(monkeypatch, mode)
    fault = run.result.fault
    first = 301 if mode == "freeze" else 300    # the sample of cycle 300 still carries its own time
    assert fault is not None and fault.code == "clock" and fault.cycle == first, fault
    u, x = run.recorder.column("u_a"), run.recorder.column("x_true_m")
    assert np.all(u[first:] == shipped_config().limits.safe_current_a)
    # the valve went safe at once: only the water load's drift through the leakage (~0.75 mm/s)
    assert np.ptp(x[first:]) < 2e-3


def test_the_runaway_bound_judges_held_cycles_too():
    """Without the input checks (the loop's default check only): the device time freezes, every
    cycle holds the command of the last new sample; the runaway bound runs on those held
    cycles and latches (no fallback) well before the piston reaches an end stop."""
    cfg = shipped_config()
    drv = SpoiltClock(cfg.plant, cfg.encoder, DT, None, STEP[0])
    drv.open()
    sup = Supervisor(stop_on_fault=False, runaway=RunawayMonitor(cfg.safety, DT))
    loop = ControlLoop(drv, build_controller("pid", cfg, DT), MinSnapStep(*STEP), SimClock(), period_s=DT,
                       limits=cfg.limits, supervisor=sup, checks=(finite_position,))
    loop.run(2.0)
    assert sup.latched is not None and sup.latched.code == "runaway", sup.latched
    assert 0.002 < drv.plant.x_m < 0.073 and drv.plant.end_stop_hits == 0


# --- row 8: a reset is refused while the frozen reading persists ------------------------------

def _light_load_config():
    """A rig whose sustained load stays under 3 kN (0.42 of stall): there the frozen check can fire."""
    import copy

    from conftest import CONFIGS

    data = copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))
    if "envelope" in data:
        data["envelope"]["load_share"] = 0.42
    return parse_config(data, "light.yaml")


class Resets:
    """A feedback check that never objects; requests `ctl reset` at the given cycles."""

    def __init__(self, sup: Supervisor, cycles: tuple[int, ...]) -> None:
        from rtctl.reference.program import ReferenceProgram

        self.sup, self.cycles, self.replies, self.hold = sup, cycles, [], ReferenceProgram(None, 0.05)

    def __call__(self, fb, t_s: float, u_last_a: float):
        if round(t_s / DT) in self.cycles:
            self.replies.append(self.sup.request_reset(self.hold))
        return None


@pytest.mark.parametrize("freeze_s", [math.inf, 0.8], ids=["for-good", "until-0.8s"])
def test_a_reset_is_refused_while_the_encoder_reads_what_it_read_at_the_fault(freeze_s):
    """Frozen for good, `ctl reset` was accepted 3 of 3 times and each re-arm drove up to
    2.6 mA blind for 0.75 s. Now each is refused, naming the fault, and no enable frame goes
    out; once the encoder reads anything else (the freeze ended), the reset is accepted."""
    cfg = _light_load_config()
    spec = f"freeze@0.3:{freeze_s}" if math.isfinite(freeze_s) else "freeze@0.3"
    drv = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, STEP[0], faults=parse_faults([spec]))
    writes = []
    write = drv.write
    drv.write = lambda u, en: (writes.append((u, en)), write(u, en))[1]
    drv.open()
    mon = SafetyMonitor(cfg, DT)
    sup = Supervisor(stop_on_fault=False, reset_healthy_cycles=100)
    resets = Resets(sup, (1000, 1300, 1600))
    loop = ControlLoop(drv, build_controller("pid", cfg, DT), MinSnapStep(*STEP), SimClock(), period_s=DT,
                       limits=cfg.limits, supervisor=sup, checks=(resets, mon), output_limits=mon.limits,
                       timing_check=mon.timing)
    loop.run(1.8)
    fault = sup.faults[0]
    assert fault.code == "frozen" and fault.cycle < 1000
    if not math.isfinite(freeze_s):
        assert len(resets.replies) == 3 and all(r.error is not None for r in resets.replies)
        for r in resets.replies:
            assert "the cause persists" in r.error and str(fault) in r.error
        assert sup.state == FAULT and all(not en for _, en in writes[fault.cycle:])
    else:
        assert "the cause persists" in resets.replies[0].error       # 1.0 s: still frozen
        assert resets.replies[1].error is None and sup.state != FAULT  # 1.3 s: the reading moved at 1.1 s
