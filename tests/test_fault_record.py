"""One Fault record (rtctl/core/fault.py) kept by the supervisor, which owns the loop's state and
controller; what a driver offers beyond the interface in its Feedback."""

from __future__ import annotations

import math

import pytest

from conftest import build_controller, shipped_config
from rtctl.core import fault
from rtctl.runtime.clock import MonotonicClock, SimClock
from rtctl.drivers.base import Driver, DriverIOError, DriverStatus, Feedback
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.drivers.backends.serial_driver import SerialDriver
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.safety import SafetyMonitor
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime.supervisor import FAULT, Supervisor

DT = 1e-3
X0 = 0.03


class Plant(Driver):
    """The loopback plant; reads fail from cycle `fail_at` on (an unplugged device)."""

    name = "plant"

    def __init__(self, fail_at: int = -1) -> None:
        cfg = shipped_config()
        self.inner = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, X0)
        self.feedback = self.inner.feedback
        self.fail_at = fail_at
        self.reads = 0

    def open(self) -> None:
        self.inner.open()

    def read(self) -> Feedback:
        self.reads += 1
        if 0 <= self.fail_at < self.reads:
            raise DriverIOError("device gone")
        return self.inner.read()

    def write(self, current_a: float, enable: bool) -> None:
        self.inner.write(current_a, enable)

    def close(self) -> None:
        self.inner.close()

    def status(self) -> DriverStatus:
        return self.inner.status()


def _loop(driver: Driver, **kw) -> tuple[ControlLoop, Supervisor]:
    cfg = shipped_config()
    sup = kw.pop("supervisor", None) or Supervisor(stop_on_fault=True)
    driver.open()
    loop = ControlLoop(driver, build_controller("pid", cfg, DT), ReferenceProgram(None, 0.05), SimClock(),
                       period_s=DT, limits=cfg.limits, supervisor=sup, **kw)
    return loop, sup


def test_a_link_failure_is_one_fault_record_with_its_code_cycle_and_time():
    loop, sup = _loop(Plant(fail_at=25))
    res = loop.run(0.1)
    latched = sup.latched
    assert isinstance(latched, fault.Fault) and latched.code == fault.LINK
    assert latched.cycle == 25 and latched.t_s == pytest.approx(25 * DT)
    assert latched.cause == fault.Cause(fault.LINK, "device gone") and str(latched) == "link: device gone"
    # the result and the history read that one record
    assert res.fault is latched and sup.faults[-1] is latched
    assert latched.as_dict() == {"code": "link", "detail": "device gone", "cycle": 25, "t_s": latched.t_s}


def test_a_fault_carries_its_code_as_a_field_from_the_check_to_the_record():
    """No text is parsed back: a check's detail may hold any words, a colon included."""
    drv = Plant()

    def odd(fb, t_s, u_last_a):
        return fault.Cause(fault.STALE_AGE, "jump: words that name another code") if t_s > 0.005 else None

    loop, sup = _loop(drv, checks=(odd,))
    loop.run(0.02)
    assert sup.latched.code == fault.STALE_AGE and sup.latched.cause.detail.startswith("jump: ")


def test_a_failing_controller_without_fallback_latches_a_controller_fault():
    class Raises:
        name = "pid"
        term_names = ("pid_p", "pid_i", "pid_d")

        def reset(self, ref, y_m, u_a):
            pass

        def update(self, ref, y_m, u_last_a, dt_s):
            raise ZeroDivisionError("boom")

        def terms(self):
            return (0.0, 0.0, 0.0)

        def innovation_m(self):
            return None

    cfg = shipped_config()
    drv = Plant()
    drv.open()
    sup = Supervisor(stop_on_fault=True)
    loop = ControlLoop(drv, Raises(), ReferenceProgram(None, 0.05), SimClock(), period_s=DT,
                       limits=cfg.limits, supervisor=sup)
    loop.run(0.05)
    assert sup.state == FAULT and sup.latched.code == fault.CONTROLLER and sup.latched.cycle == 0


def test_the_safety_checks_name_their_fault_code():
    cfg = shipped_config()
    drv = Plant()
    loop, sup = _loop(drv, checks=(SafetyMonitor(cfg, DT),))
    drv.inner.feedback.position_m = 1.0   # far outside the stroke
    loop.run(0.01)
    assert sup.latched.code == fault.OUT_OF_RANGE and str(sup.latched).startswith("out-of-range: ")


def test_the_supervisor_owns_the_active_controller():
    cfg = shipped_config()
    loop, sup = _loop(Plant(), supervisor=Supervisor(stop_on_fault=False))
    assert loop.controller is sup.controller and loop.reference is sup.reference
    new = build_controller("smc-sob", cfg, DT)
    sup.request_switch(new)
    loop.run(0.02)
    assert loop.controller is new is sup.controller
    with pytest.raises(AttributeError):
        loop.controller = build_controller("pid", cfg, DT)   # read-only: only the supervisor sets it


def test_what_a_driver_offers_beyond_the_interface_is_in_its_feedback():
    """The side channels are fields of `Feedback`: NaN where a device has none (no flags)."""
    assert not hasattr(Driver, "capabilities")
    cfg = shipped_config()
    sim = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, 0.03)
    sim.open()
    fb = sim.read()
    assert math.isnan(fb.heartbeat_rx_s)                        # the simulated device sends none
    assert fb.true_position_m == pytest.approx(0.03) and fb.force_n == 0.0
    rig = SerialDriver("/dev/null", handshake=False, resolution_mm=0.01)
    assert rig.feedback.heartbeat_rx_s == -math.inf              # none yet
    assert math.isnan(rig.feedback.true_position_m) and math.isnan(rig.feedback.force_n)


def test_the_heartbeat_check_follows_the_feedback():
    cfg = shipped_config()
    for last, trips in ((math.nan, False), (-math.inf, True)):
        drv = Plant()
        drv.open()
        mon = SafetyMonitor(cfg, DT)
        fb = drv.read()
        fb.heartbeat_rx_s = last
        assert mon(fb, 0.0, 0.0) is None
        mon._t_first -= 10.0   # ten seconds without a heartbeat
        fb = drv.read()
        fb.heartbeat_rx_s = last
        cause = mon(fb, DT, 0.0)
        assert (cause is not None and cause.code == fault.HEARTBEAT) == trips


def test_a_clock_declares_its_spin_and_overshoot():
    sim, wall = SimClock(), MonotonicClock(150e-6)
    assert sim.spin_s == 0.0 and math.isnan(sim.sleep_overshoot_s)
    assert wall.spin_s == 150e-6
