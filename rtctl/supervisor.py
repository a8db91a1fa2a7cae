"""The loop's supervisor: lifecycle, controller switching, runaway supervision, fallback and the fault latch.

    configured -> armed (valve enabled) -> running -> stopping;  any state -> fault

Only armed and running send a current other than the safe one. A fault writes the
safe current at once and latches: only an explicit `reset` re-arms, never time.

Other threads (control socket, signal handler) post requests; the loop commits them
between read and update (`commit`), so nothing the loop does waits on them. A
request's heavy part (building a controller, loading a scenario) is done by the
requester before posting. Requests are single slots (the latest wins), flagged by
`pending`: the requester fills a slot, then sets the flag; the loop clears the flag,
then empties the slots, so no request is lost without a lock in the loop.

Runaway supervision (`runaway`, a rtctl.safety.RunawayMonitor, judged by the loop every
active cycle): a controller that stops following the reference, or whose observer loses
the measurement, is replaced by the fallback controller; if the fallback runs away too,
or there is none, the fault latches and the valve goes safe.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from queue import SimpleQueue
from typing import Any, Protocol

from rtctl.controllers import CONTROLLER_NAMES
from rtctl.controllers.base import Controller
from rtctl.reference import MinSnapStep, Reference, RefSample, min_snap_duration_s
from rtctl.safety import RUNAWAY_KEYS, RunawayMonitor

# Lifecycle states as plain ints (compared once per cycle); STATE_NAMES[state] is the name.
CONFIGURED, ARMED, RUNNING, STOPPING, FAULT = range(5)
STATE_NAMES: tuple[str, ...] = ("configured", "armed", "running", "stopping", "fault")


def controller_id(name: str) -> int:
    """Index of a controller in CONTROLLER_NAMES (the telemetry's ctl_id), -1 if unknown."""
    return CONTROLLER_NAMES.index(name) if name in CONTROLLER_NAMES else -1


class LoopView(Protocol):
    """What the supervisor touches of the loop (rtctl.loop.ControlLoop)."""

    controller: Controller
    reference: Reference
    ref: RefSample
    u_a: float
    period_s: float
    checks: tuple[Any, ...]
    limits: Any             # rtctl.config.LimitsConfig: safe_current_a

    def set_controller(self, controller: Controller) -> None: ...


@dataclass(frozen=True, slots=True)
class Event:
    """Something the supervisor did, for the log (written by a non-real-time thread)."""

    t_s: float
    cycle: int
    kind: str       # "arm", "switch", "fallback", "fault", "reset", "reference", "stop", "refused"
    message: str


class Request:
    """A request posted to the loop; `done` is set once the loop has committed or refused it."""

    __slots__ = ("payload", "on_commit", "done", "error", "cycle")

    def __init__(self, payload: Any = None, on_commit: Callable[[float, Any], None] | None = None) -> None:
        self.payload = payload
        self.on_commit = on_commit
        self.done = threading.Event()
        self.error: str | None = None
        self.cycle = -1

    def finish(self, cycle: int, error: str | None = None) -> None:
        self.cycle = cycle
        self.error = error
        self.done.set()

    def wait(self, timeout_s: float) -> bool:
        return self.done.wait(timeout_s)


def describe_failure(failure: object) -> str:
    if isinstance(failure, BaseException):
        return f"raised {type(failure).__name__}: {failure}"
    return f"non-finite output ({failure})"


class Supervisor:
    """Lifecycle state, request slots, fallback controller and fault latch of one loop.

    `stop_on_fault`: the loop ends at a fault (HIL runs); otherwise it keeps cycling,
    valve safe and disabled, until a reset or a stop (the daemon).
    """

    def __init__(self, *, fallback: Controller | None = None, stop_on_fault: bool = True,
                 fault_history: int = 20, runaway: RunawayMonitor | None = None,
                 reset_healthy_cycles: int = 1) -> None:
        self.state = CONFIGURED
        # A reset is refused until the feedback has passed every check for this many cycles
        # in a row (the loop counts them in `healthy_cycles`; `last_cause` is the latest refusal).
        self.reset_healthy_cycles = max(1, reset_healthy_cycles)
        self.healthy_cycles = 0
        self.last_cause: str | None = None
        self.fallback = fallback
        self.runaway = runaway
        # The first runaway trip of the run: {cause, cycle, t_s, controller}; None if none.
        self.first_runaway: dict[str, Any] | None = None
        # While the fallback runs in place of a failed controller: {controller, cause, cycle}.
        self.fallback_info: dict[str, Any] | None = None
        self.runaway_code = 0   # RunawayMonitor code behind the active fallback (telemetry), 0 if none
        self.stop_on_fault = stop_on_fault
        self.fault: str | None = None       # the latched fault, None when clear
        self.fault_cycle = -1
        self.fault_t_s = math.nan
        self.faults: deque[tuple[float, int, str]] = deque(maxlen=fault_history)
        self.events: SimpleQueue[Event] = SimpleQueue()
        self.switches = 0
        self.fallbacks = 0
        self.pending = False
        self._stop = False
        self._arm = False
        self._reset: Request | None = None
        self._switch: Request | None = None
        self._reference: Request | None = None
        self._lock = threading.Lock()  # serialises requesters; the loop never takes it

    # --- requests (any thread; the loop applies them at its next cycle) ------------------

    def _post(self, slot: str, req: Request) -> Request:
        with self._lock:
            setattr(self, slot, req)
            self.pending = True
        return req

    def request_switch(self, controller: Controller) -> Request:
        """Make `controller` (already built, not yet seeded) the active one."""
        return self._post("_switch", Request(controller))

    def request_reference(self, program: "ReferenceProgram",
                          on_commit: Callable[[float, Any], None] | None = None) -> Request:
        """Track `program` from the next cycle; `on_commit(t_s, loop)` runs in the loop when it starts."""
        return self._post("_reference", Request(program, on_commit))

    def request_reset(self, hold: "ReferenceProgram") -> Request:
        """Clear the fault latch and re-arm, holding where the piston is (`hold`: a program with no target)."""
        return self._post("_reset", Request(hold))

    def request_arm(self) -> None:
        """Arm at the next cycle (the loop asks for this when it starts)."""
        self._arm = True
        self.pending = True

    def request_stop(self) -> None:
        """Stop at the next cycle. Only sets flags: safe to call from a signal handler."""
        self._stop = True
        self.pending = True

    @property
    def stop_requested(self) -> bool:
        return self._stop

    # --- called by the loop -------------------------------------------------------------

    def commit(self, loop: LoopView, cycle: int, t_s: float, y_m: float) -> None:
        """Apply the pending requests between read and update: stop, reset, reference, switch, arm."""
        self.pending = False
        if self._stop:
            self.state = STOPPING
            for slot in ("_reset", "_reference", "_switch"):
                req = getattr(self, slot)
                if req is not None:
                    setattr(self, slot, None)
                    req.finish(cycle, "the loop is stopping")
            return
        req = self._reset
        if req is not None:
            self._reset = None
            if self.state != FAULT:
                req.finish(cycle, f"not in fault (state {STATE_NAMES[self.state]})")
            elif not math.isfinite(y_m):
                req.finish(cycle, "no valid position feedback: the fault stays latched")
            elif self.healthy_cycles < self.reset_healthy_cycles:
                req.finish(cycle, f"the feedback has been healthy for {self.healthy_cycles} of the "
                                  f"{self.reset_healthy_cycles} cycles a reset needs (last: {self.last_cause}): "
                                  "the fault stays latched")
            else:
                for check in loop.checks:
                    reset = getattr(check, "reset", None)
                    if reset is not None:
                        reset()
                self._begin_reference(loop, req.payload, t_s, y_m)
                self.fault = None
                self.state = CONFIGURED
                self._arm = True
                self.events.put(Event(t_s, cycle, "reset", "fault cleared by request"))
                req.finish(cycle)
        req = self._reference
        if req is not None:
            self._reference = None
            # From the reference being tracked; when not yet tracking, from where the piston is.
            tracking = self.state == ARMED or self.state == RUNNING
            x_from = loop.ref.x_m if tracking else y_m
            if math.isfinite(x_from):
                self._begin_reference(loop, req.payload, t_s, x_from)
                if req.on_commit is not None:
                    req.on_commit(t_s, loop)
                self.events.put(Event(t_s, cycle, "reference", req.payload.label))
                req.finish(cycle)
            else:
                req.finish(cycle, "no valid position to start the reference from")
        req = self._switch
        if req is not None:
            self._switch = None
            new = req.payload
            old = loop.controller
            # Bumpless: seeded from the measurement, the reference and the current now applied.
            if math.isfinite(y_m):
                new.reset(loop.ref, y_m, loop.u_a)
            loop.set_controller(new)
            self.switches += 1
            self.fallback_info = None
            self.runaway_code = 0
            if self.runaway is not None:
                self.runaway.restart()
            self.events.put(Event(t_s, cycle, "switch", f"{old.name} -> {new.name}"))
            req.finish(cycle)
        if self._arm:
            self._arm = False
            if self.state == CONFIGURED and math.isfinite(y_m):
                loop.controller.reset(loop.ref, y_m, loop.u_a)
                if self.runaway is not None:
                    self.runaway.reset()
                self.state = ARMED
                self.events.put(Event(t_s, cycle, "arm", loop.controller.name))

    @staticmethod
    def _begin_reference(loop: LoopView, program: "ReferenceProgram", t_s: float, x_from_m: float) -> None:
        program.begin(t_s, x_from_m)
        loop.reference = program
        program.sample(t_s, loop.ref)

    def latch(self, cycle: int, t_s: float, cause: str) -> None:
        """Latch a fault (the loop then sends the safe current). A second fault keeps the first."""
        if self.state == FAULT:
            return
        self.state = FAULT
        self.fault = cause
        self.fault_cycle = cycle
        self.fault_t_s = t_s
        self.faults.append((t_s, cycle, cause))
        self.events.put(Event(t_s, cycle, "fault", cause))

    def controller_failed(self, loop: LoopView, cycle: int, t_s: float, y_m: float,
                          failure: object) -> float:
        """The active controller raised or returned a non-finite value: the fallback takes over
        (seeded bumplessly) and its command is returned; without one, fault and return NaN."""
        failed = loop.controller
        fb = self.fallback
        if fb is not None and fb is not failed and math.isfinite(y_m):
            try:
                fb.reset(loop.ref, y_m, loop.u_a)
                u = fb.update(loop.ref, y_m, loop.u_a, loop.period_s)
            except Exception:  # noqa: BLE001 - a broken fallback is a fault, below
                u = math.nan
            if math.isfinite(u):
                self._fell_back(loop, fb, cycle, t_s, f"controller {failed.name} {describe_failure(failure)}")
                return u
        self.latch(cycle, t_s, f"controller {failed.name}: {describe_failure(failure)}")
        return math.nan

    def _fell_back(self, loop: LoopView, fb: Controller, cycle: int, t_s: float, cause: str) -> None:
        failed = loop.controller
        loop.set_controller(fb)
        self.fallbacks += 1
        self.fallback_info = {"controller": fb.name, "replaced": failed.name, "cause": cause,
                              "cycle": cycle, "t_s": t_s}
        self.runaway_code = 0   # set by the caller when the cause is a runaway
        if self.runaway is not None:
            self.runaway.restart()
        self.events.put(Event(t_s, cycle, "fallback", f"{cause}; replaced by {fb.name}"))

    def runaway_tripped(self, loop: LoopView, cycle: int, t_s: float, y_m: float, code: int) -> float:
        """The active controller ran away (`code` from `runaway.check`): the fallback takes over
        and its command is returned; if the active one is the fallback (or of its kind), or
        there is none, the fault latches and NaN is returned.

        The fallback starts afresh (`Controller.restart`), not bumplessly from the current now
        applied: that current is the runaway's, and a PID seeded with it (its integrator
        holding a saturated command) would carry the runaway on for seconds. The output
        limits' slew limit takes the valve from the runaway's current to the fallback's in a
        ramp (no step beyond the configured slew)."""
        failed = loop.controller
        rw = self.runaway
        why = rw.describe(code) if rw is not None else RUNAWAY_KEYS[code]
        cause = f"runaway ({RUNAWAY_KEYS[code]}) of {failed.name}: {why}"
        if self.first_runaway is None:
            self.first_runaway = {"cause": cause, "cycle": cycle, "t_s": t_s, "controller": failed.name}
        fb = self.fallback
        if fb is not None and fb is not failed and fb.name != failed.name and math.isfinite(y_m):
            try:
                fb.restart(loop.ref, y_m, loop.limits.safe_current_a)
                u = fb.update(loop.ref, y_m, loop.u_a, loop.period_s)
            except Exception:  # noqa: BLE001 - a broken fallback is a fault, below
                u = math.nan
            if math.isfinite(u):
                self._fell_back(loop, fb, cycle, t_s, cause)
                self.runaway_code = code
                return u
        self.latch(cycle, t_s, cause if fb is None or fb.name != failed.name
                   else f"{cause} (the fallback itself; no other fallback)")
        return math.nan


class ReferenceProgram(Reference):
    """What the daemon tracks: a min-snap move, then a hold or a scenario's reference.

    When the loop commits the program (`begin`), it moves from where the reference is
    to `target_m` at a peak speed of `speed_m_s` (a program without a target holds
    where it starts), then either holds the target or plays `then`, a scenario's
    reference on its own time base starting at 0 when the move ends. The move starts
    with zero velocity, so a program replacing a moving reference has a velocity step.
    """

    def __init__(self, target_m: float | None, speed_m_s: float, then: Reference | None = None,
                 label: str = "") -> None:
        if not speed_m_s > 0.0:
            raise ValueError("speed_m_s must be > 0")
        self.target_m = target_m
        self.speed_m_s = speed_m_s
        self.then = then
        self.label = label or ("hold" if target_m is None else f"set-point {target_m * 1e3:g} mm")
        self._unit = MinSnapStep(0.0, 1.0, 0.0, 1.0)
        self._u = RefSample()
        self.t0_s = 0.0
        self.x0_m = 0.0 if target_m is None else target_m
        self.d_m = 0.0
        self.move_s = 0.0

    def begin(self, t_s: float, x_from_m: float) -> None:
        """Start at loop time `t_s` from position `x_from_m` (called by the loop; allocates nothing)."""
        target = x_from_m if self.target_m is None else self.target_m
        d = target - x_from_m
        self.t0_s = t_s
        self.x0_m = x_from_m
        self.d_m = d
        self.move_s = min_snap_duration_s(d, self.speed_m_s) if d != 0.0 else 0.0
        if self.then is not None:
            self.then.reset()

    def sample(self, t_s: float, out: RefSample) -> None:
        tau = t_s - self.t0_s
        T = self.move_s
        if tau < T:
            u = self._u
            self._unit.sample(tau / T, u)
            d = self.d_m
            out.x_m = self.x0_m + d * u.x_m
            out.v_m_s = d / T * u.v_m_s
            out.a_m_s2 = d / (T * T) * u.a_m_s2
            out.j_m_s3 = d / (T * T * T) * u.j_m_s3
        elif self.then is None:
            out.x_m = self.x0_m + self.d_m
            out.v_m_s = out.a_m_s2 = out.j_m_s3 = 0.0
        else:
            self.then.sample(tau - T, out)
