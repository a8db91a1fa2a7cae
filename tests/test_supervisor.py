"""The supervisor in the loop: lifecycle, bumpless switching, fallback, fault latch, stop, reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import build_controller, shipped_config
from rtctl.core.fault import OVERRUN, Cause
from rtctl.drivers.base import Driver, DriverStatus, Feedback
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.runtime.clock import SimClock
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.controllers.base import Controller
from rtctl.runtime.hooks import finite_position
from rtctl.runtime.loop import ControlLoop
from rtctl.reference import RefSample
from rtctl.reference.program import ReferenceProgram
from rtctl.controllers import controller_id
from rtctl.runtime.supervisor import ARMED, FAULT, RUNNING, STOPPING, Supervisor
from rtctl.telemetry.writer import TelemetryRing

DT = 1e-3
X0 = 0.03
COL = None  # filled by _rows


def buildable() -> list[str]:
    """The controllers this tree can build now (all three once the SMC gains are configured)."""
    out = []
    for name in CONTROLLER_NAMES:
        try:
            build_controller(name, shipped_config(), DT)
        except Exception:  # noqa: BLE001 - not there yet
            continue
        out.append(name)
    return out


class Spy(Driver):
    """The loopback plant with every command recorded, and feedback that can be made invalid."""

    name = "spy"

    def __init__(self) -> None:
        cfg = shipped_config()
        self.inner = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, X0)
        self.writes: list[tuple[float, bool]] = []
        self.bad_reads = 0

    def open(self) -> None:
        self.inner.open()

    def read(self) -> Feedback:
        fb = self.inner.read()
        if self.bad_reads > 0:
            self.bad_reads -= 1
            fb.position_m = math.nan
        elif not math.isfinite(fb.position_m):
            fb.position_m = self.inner.plant.x_m
        return fb

    def write(self, current_a: float, enable: bool) -> None:
        self.writes.append((current_a, enable))
        self.inner.write(current_a, enable)

    def close(self) -> None:
        self.inner.close()

    def status(self) -> DriverStatus:
        return self.inner.status()


class At:
    """A feedback check that never objects but runs actions at chosen cycles (in the loop thread)."""

    def __init__(self, actions: dict[int, object]) -> None:
        self.actions = actions
        self.resets = 0

    def __call__(self, fb: Feedback, t_s: float, u_last_a: float) -> None:
        action = self.actions.get(int(round(t_s / DT)))
        if action is not None:
            action()
        return None

    def reset(self) -> None:
        self.resets += 1


class Failing(Controller):
    """A controller that behaves like PID until cycle `at`, then raises or returns NaN."""

    name = "pid"
    term_names = ("pid_p", "pid_i", "pid_d")

    def __init__(self, at: int, how: str) -> None:
        self.inner = build_controller("pid", shipped_config(), DT)
        self.at, self.how, self.n = at, how, 0

    def reset(self, ref, y_m, u_a):
        self.inner.reset(ref, y_m, u_a)

    def update(self, ref, y_m, u_last_a, dt_s):
        self.n += 1
        if self.n > self.at:
            if self.how == "raise":
                raise ZeroDivisionError("boom")
            return math.nan
        return self.inner.update(ref, y_m, u_last_a, dt_s)

    def terms(self):
        return self.inner.terms()


def _loop(controller: Controller | None = None, *, fallback: Controller | None = None,
          stop_on_fault: bool = False, checks=(), target_m: float | None = None):
    cfg = shipped_config()
    drv = Spy()
    drv.open()
    ctl = controller or build_controller("pid", cfg, DT)
    sup = Supervisor(fallback=fallback, stop_on_fault=stop_on_fault)
    terms = {controller_id(n): build_controller(n, cfg, DT).term_names for n in buildable()}
    ring = TelemetryRing(20000, terms)
    hold = ReferenceProgram(target_m, 0.05)
    sup.request_reference(hold)
    loop = ControlLoop(drv, ctl, hold, SimClock(), period_s=DT, limits=cfg.limits,
                       supervisor=sup, checks=(*checks, finite_position), sink=ring)
    return loop, sup, drv, ring


def _rows(ring: TelemetryRing) -> dict[str, np.ndarray]:
    out = ring.expand(ring.take(ring.available()))
    return {c: out[:, i] for i, c in enumerate(ring.columns)}


def test_arms_at_start_runs_and_stops_on_the_safe_current():
    loop, sup, drv, ring = _loop()
    res = loop.run(0.2)
    r = _rows(ring)
    safe = shipped_config().limits.safe_current_a
    assert res.cycles == 200 and res.fault is None and sup.state == STOPPING
    assert r["state_id"][0] == ARMED and (r["state_id"][1:200] == RUNNING).all()
    assert r["state_id"][-1] == STOPPING and r["u_a"][-1] == safe and len(r["t_s"]) == 201
    assert all(en for _, en in drv.writes[:200]) and drv.writes[-1] == (safe, False)
    # the hold program started where the piston was: no reference jump at start
    assert r["x_ref_m"][0] == pytest.approx(X0, abs=shipped_config().encoder.resolution_m)


def test_fault_sends_safe_at_once_latches_and_needs_a_reset():
    safe = shipped_config().limits.safe_current_a
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,))
    replies = {}
    check.actions = {
        20: lambda: setattr(drv, "bad_reads", 1),                    # one bad sample at cycle 21
        100: lambda: replies.setdefault("reset", sup.request_reset(ReferenceProgram(None, 0.05))),
    }
    res = loop.run(0.2)
    r = _rows(ring)
    state = r["state_id"]
    assert res.cycles == 200 and sup.latched is None and sup.state == STOPPING
    assert (state[21:100] == FAULT).all()  # feedback came back at cycle 22: still latched
    assert drv.writes[21] == (safe, False) and all(w == (safe, False) for w in drv.writes[21:100])
    assert replies["reset"].error is None
    assert replies["reset"].cycle == 100 and state[100] == ARMED and (state[101:200] == RUNNING).all()
    assert check.resets == 1 and drv.writes[101][1] is True
    assert "no valid encoder position" in str(sup.faults[0])
    # the reset holds where the piston is
    assert r["x_ref_m"][100] == pytest.approx(r["y_meas_m"][100])


def test_reset_is_refused_when_not_in_fault_or_without_feedback():
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,))
    got = {}
    check.actions = {
        10: lambda: got.setdefault("running", sup.request_reset(ReferenceProgram(None, 0.05))),
        30: lambda: setattr(drv, "bad_reads", 100),
        50: lambda: got.setdefault("nofb", sup.request_reset(ReferenceProgram(None, 0.05))),
    }
    loop.run(0.1)
    assert "not in fault" in got["running"].error
    assert "no valid position" in got["nofb"].error and sup.latched is not None


def test_stop_request_ends_at_that_cycle_with_the_safe_current():
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,))
    check.actions = {50: sup.request_stop}
    res = loop.run(1.0)
    r = _rows(ring)
    assert res.cycles == 50 and len(r["t_s"]) == 51 and r["t_s"][-1] == pytest.approx(0.05)
    assert r["state_id"][-1] == STOPPING and drv.writes[-1] == (shipped_config().limits.safe_current_a, False)
    assert len(drv.writes) == 51


def test_switches_in_order_between_read_and_update_bumplessly():
    """Each buildable controller in turn (PID -> SMC S-Ob -> SMC S/D-Ob once they exist)."""
    names = buildable()
    cfg = shipped_config()
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,), target_m=0.04)
    reqs = []
    seeds = []

    def switch(name):
        ctl = build_controller(name, cfg, DT)
        reset = ctl.reset

        def spy_reset(ref, y_m, u_a):
            seeds.append((ref.x_m, y_m, u_a))
            reset(ref, y_m, u_a)
        ctl.reset = spy_reset
        return lambda: reqs.append(sup.request_switch(ctl))

    at = [600 + 300 * i for i in range(len(names))]
    check.actions = {k: switch(n) for k, n in zip(at, names)}
    loop.run(0.6 + 0.3 * len(names) + 0.2)
    r = _rows(ring)
    assert sup.switches == len(names) and loop.controller.name == names[-1]
    before = ["pid", *names[:-1]]
    for k, name, prev, req, (x_ref, y, u_a) in zip(at, names, before, reqs, seeds):
        assert req.cycle == k and req.error is None
        assert r["ctl_id"][k - 1] == controller_id(prev) and r["ctl_id"][k] == controller_id(name)
        # seeded from that cycle's measurement and the current applied in the cycle before
        assert y == r["y_meas_m"][k] and u_a == r["u_a"][k - 1] and x_ref == r["x_ref_m"][k]
        jump = abs(r["u_a"][k] - r["u_a"][k - 1])
        assert jump <= 0.5e-3, f"switch to {name}: current jump {jump * 1e3:.3f} mA"
    assert abs(r["y_meas_m"][-2] - 0.04) < 5e-4  # still holding the set-point


def test_a_requester_wakes_only_after_the_command_of_its_cycle_is_written():
    """A requester woken mid-cycle takes the interpreter lock at the loop's next system call
    (the command write on a real link) and holds the cycle up: the loop answers a committed
    request only once the cycle's command is out, a refused one likewise."""
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,), target_m=0.04)
    reqs = []
    check.actions = {100: lambda: reqs.append(sup.request_switch(build_controller("pid", shipped_config(), DT))),
                     200: lambda: reqs.append(sup.request_reset(ReferenceProgram(None, 0.05)))}  # refused
    woken_at_write: list[bool] = []
    write = drv.write

    def spy_write(current_a, enable):
        if reqs and len(woken_at_write) < 2 and round(loop.t_s / DT) in (100, 200):
            woken_at_write.append(reqs[-1].done.is_set())
        write(current_a, enable)
    drv.write = spy_write
    loop.run(0.3)
    assert woken_at_write == [False, False]
    assert [r.cycle for r in reqs] == [100, 200] and all(r.done.is_set() for r in reqs)
    assert reqs[0].error is None and reqs[1].error.startswith("not in fault")


@pytest.mark.parametrize("how", ["raise", "nan"])
def test_failing_controller_is_replaced_by_the_fallback(how):
    fallback = build_controller("pid", shipped_config(), DT)
    loop, sup, drv, ring = _loop(Failing(100, how), fallback=fallback)
    res = loop.run(0.3)
    r = _rows(ring)
    assert res.fault is None and sup.fallbacks == 1 and loop.controller is fallback
    assert (r["state_id"][1:300] == RUNNING).all()
    assert abs(r["u_a"][100] - r["u_a"][99]) < 1e-4  # bumpless: seeded from the last current
    events = []
    while not sup.events.empty():
        events.append(sup.events.get())
    fb_events = [e for e in events if e.kind == "fallback"]
    assert len(fb_events) == 1 and fb_events[0].cycle == 100
    assert ("ZeroDivisionError" if how == "raise" else "non-finite") in fb_events[0].message


def test_failing_controller_without_fallback_faults():
    loop, sup, drv, ring = _loop(Failing(10, "raise"), stop_on_fault=True)
    res = loop.run(0.3)
    assert res.cycles == 10 and res.fault.cycle == 10 and "raised ZeroDivisionError: boom" in str(res.fault)
    assert sup.state == FAULT and drv.writes[-1] == (shipped_config().limits.safe_current_a, False)


def test_setpoint_program_moves_smoothly_from_the_reference_at_commit():
    check = At({})
    loop, sup, drv, ring = _loop(checks=(check,))
    prog = ReferenceProgram(0.05, 0.05)
    check.actions = {100: lambda: sup.request_reference(prog)}
    loop.run(1.0)
    r = _rows(ring)
    x, v = r["x_ref_m"][:-1], r["v_ref_m_s"][:-1]
    assert x[99] == pytest.approx(X0, abs=1e-5) and x[100] == pytest.approx(x[99], abs=1e-9)
    assert np.max(np.abs(np.diff(x))) < 0.05 * DT * 1.01  # never faster than the set-point speed
    assert np.max(v) == pytest.approx(0.05, rel=0.01) and x[-1] == pytest.approx(0.05)
    assert prog.move_s == pytest.approx(35 / 16 * (0.05 - x[99]) / 0.05)


def test_scenario_program_plays_its_reference_after_the_lead_in():
    then_ref = RefSample()

    class Ramp:
        def reset(self):
            pass

        def sample(self, t_s, out):
            out.x_m, out.v_m_s, out.a_m_s2, out.j_m_s3 = 0.04 + 0.01 * t_s, 0.01, 0.0, 0.0

    prog = ReferenceProgram(0.04, 0.05, then=Ramp(), label="scenario ramp")
    prog.begin(1.0, 0.03)
    prog.sample(1.0 + prog.move_s + 0.5, then_ref)
    assert then_ref.x_m == pytest.approx(0.045) and then_ref.v_m_s == 0.01
    prog.sample(1.0, then_ref)
    assert then_ref.x_m == pytest.approx(0.03) and then_ref.v_m_s == 0.0


def test_output_limits_hook_shapes_the_command():
    class HalfAmp:
        def __init__(self):
            self.calls = []

        def apply(self, u_cmd_a, y_m, u_last_a):
            self.calls.append((u_cmd_a, y_m, u_last_a))
            return 0.5e-3

    cfg = shipped_config()
    drv = Spy()
    drv.open()
    shaper = HalfAmp()
    loop = ControlLoop(drv, build_controller("pid", cfg, DT), ReferenceProgram(0.05, 0.05), SimClock(),
                       period_s=DT, limits=cfg.limits, output_limits=shaper)
    loop.run(0.05)
    assert len(shaper.calls) == 50 and all(w == (0.5e-3, True) for w in drv.writes[:50])
    assert all(c[2] == 0.5e-3 for c in shaper.calls[1:])  # it sees the current last sent


def test_timing_check_latches_a_fault_and_the_next_cycle_is_safe():
    seen = []

    held = []

    def burst(missed, u_a):
        seen.append(missed)
        held.append(u_a)
        return Cause(OVERRUN, "overrun burst") if len(seen) == 30 else None

    cfg = shipped_config()
    drv = Spy()
    drv.open()
    sup = Supervisor(stop_on_fault=False)
    loop = ControlLoop(drv, build_controller("pid", cfg, DT), ReferenceProgram(None, 0.05), SimClock(),
                       period_s=DT, limits=cfg.limits, supervisor=sup, timing_check=burst)
    loop.run(0.06)
    assert set(seen) == {0} and str(sup.latched) == "overrun: overrun burst" and sup.latched.cycle == 29
    assert held[:30] == [w[0] for w in drv.writes[:30]]     # it sees the current just written (held over a stall)
    assert drv.writes[29][1] is True and all(w == (cfg.limits.safe_current_a, False) for w in drv.writes[30:])
