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

Runaway supervision (`runaway`, a rtctl.runtime.runaway.RunawayMonitor, judged by the loop every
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
from typing import Any

from rtctl.controllers import controller_id
from rtctl.controllers.base import Controller
from rtctl.core.fault import FROZEN, RUNAWAY, Cause, Fault
from rtctl.core.lifecycle import ARMED, CONFIGURED, FAULT, RUNNING, STATE_NAMES, STOPPING
from rtctl.reference import Reference, RefSample
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime.runaway import RunawayMonitor



# What a commit asks of the loop (`Supervisor.commit`'s flags): the supervisor decides, the
# loop acts on the controllers and checks it owns.
SEED = 1 << 0           # seed the active controller bumplessly (a switch, or arming)
RESET_CHECKS = 1 << 1   # a fault was cleared: forget the checks' history


@dataclass(frozen=True, slots=True)
class Event:
    """Something the supervisor did, for the log (written by a non-real-time thread)."""

    t_s: float
    cycle: int
    kind: str       # "arm", "switch", "fallback", "fault", "reset", "reference"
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

    def wait(self, timeout_s: float) -> bool:
        return self.done.wait(timeout_s)


def describe_failure(failure: object) -> str:
    """How a controller's update failed: what it raised, or the non-finite value it returned."""
    if isinstance(failure, BaseException):
        return f"raised {type(failure).__name__}: {failure}"
    return f"non-finite output ({failure})"


class Supervisor:
    """Lifecycle state, active controller and reference, request slots, fallback and fault latch of one loop.

    The one owner of every state change of a loop: the loop reports what it saw
    (`feedback_judged`, `command_sent`, `fallback_for` / `handed_over`, `latch`, `finish`)
    and reads back `state`, `controller` and `reference`; it sets none of them. The loop
    alone calls the controllers. The one fault record: `latched` (the fault in force, None
    when clear), also the newest entry of `faults` (every fault of the run, oldest first).
    `stop_on_fault`: the loop ends at a fault (`ends_run`); otherwise it keeps cycling,
    valve safe and disabled, until a reset or a stop (the daemon).
    """

    def __init__(self, *, fallback: Controller | None = None, stop_on_fault: bool = True,
                 fault_history: int = 20, runaway: RunawayMonitor | None = None,
                 reset_healthy_cycles: int = 1) -> None:
        self.state = CONFIGURED
        # A reset is refused until the feedback has passed every check for this many cycles
        # in a row (counted in `healthy_cycles`; `last_cause` is the latest refusal).
        self.reset_healthy_cycles = max(1, reset_healthy_cycles)
        self.healthy_cycles = 0
        self.last_cause: Cause | None = None
        # A latched `frozen` fault persists until the encoder reading changes: the reading then
        # and whether it has changed since.
        self._frozen_y = math.nan
        self._frozen_moved = True
        self.controller: Controller | None = None   # the active controller (set by `attach`)
        self.controller_id = -1                     # its index in CONTROLLER_NAMES (telemetry)
        self.reference: Reference | None = None     # what the loop tracks
        self.fallback = fallback
        self.runaway = runaway
        # The first runaway trip of the run: {cause, cycle, t_s, controller}; None if none.
        self.first_runaway: dict[str, Any] | None = None
        # While the fallback runs in place of a failed controller: {controller, cause, cycle}.
        self.fallback_info: dict[str, Any] | None = None
        self.runaway_code = 0   # RunawayMonitor code behind the active fallback (telemetry), 0 if none
        self.stop_on_fault = stop_on_fault
        self.latched: Fault | None = None   # the latched fault, None when clear
        self.faults: deque[Fault] = deque(maxlen=fault_history)   # every fault latched, oldest first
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
        # Committed requests whose requesters are still asleep: woken by `deliver` once the
        # cycle's command is out (a requester woken mid-cycle takes the interpreter lock at the
        # loop's next system call, the command write, and holds the loop up until it lets go).
        self._answered: list[Request] = []

    @property
    def ends_run(self) -> bool:
        """The loop ends now: stopping, or faulted with `stop_on_fault`."""
        return self.state == STOPPING or (self.state == FAULT and self.stop_on_fault)

    def attach(self, controller: Controller, reference: Reference) -> None:
        """The loop's initial controller and reference (the loop's constructor calls this)."""
        self._activate(controller)
        self.reference = reference

    def _activate(self, controller: Controller) -> None:
        self.controller = controller
        self.controller_id = controller_id(controller.name)

    # --- requests (any thread; the loop applies them at its next cycle) ------------------

    def _post(self, slot: str, req: Request) -> Request:
        with self._lock:
            setattr(self, slot, req)
            self.pending = True
        return req

    def request_switch(self, controller: Controller) -> Request:
        """Make `controller` (already built, not yet seeded) the active one."""
        return self._post("_switch", Request(controller))

    def request_reference(self, program: ReferenceProgram,
                          on_commit: Callable[[float], None] | None = None) -> Request:
        """Track `program` from the next cycle; `on_commit(t_s)` runs in the loop when it starts."""
        return self._post("_reference", Request(program, on_commit))

    def request_reset(self, hold: ReferenceProgram) -> Request:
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

    def feedback_judged(self, cycle: int, t_s: float, cause: Cause | None, y_m: float = math.nan) -> None:
        """This cycle's feedback (reading `y_m`) passed every check (`cause` None), or failed
        one: latch it."""
        if not self._frozen_moved and y_m == y_m and y_m != self._frozen_y:
            self._frozen_moved = True
        if cause is None:
            self.healthy_cycles += 1
            return
        self.healthy_cycles = 0
        self.last_cause = cause
        if self.state != FAULT:
            self.latch(cause, cycle, t_s)
            if cause.code == FROZEN:
                self._frozen_y, self._frozen_moved = y_m, False

    def command_sent(self) -> None:
        """The first command of an armed loop went out: running."""
        if self.state == ARMED:
            self.state = RUNNING

    def finish(self) -> None:
        """The loop has ended (the valve goes safe): stopping, unless a fault is latched."""
        if self.state != FAULT:
            self.state = STOPPING
        self.deliver()

    def deliver(self) -> None:
        """Wake the requesters of the requests committed or refused so far (the loop calls this
        after its command is written)."""
        answered, self._answered = self._answered, []
        for req in answered:
            req.done.set()

    def _answer(self, req: Request, cycle: int, error: str | None = None) -> None:
        req.cycle = cycle
        req.error = error
        self._answered.append(req)

    def latch(self, cause: Cause, cycle: int, t_s: float) -> None:
        """Latch a fault (the loop then sends the safe current). A second fault keeps the first."""
        if self.state == FAULT:
            return
        fault = Fault(cause, cycle, t_s)
        self.state = FAULT
        self.latched = fault
        self.faults.append(fault)
        self.events.put(Event(t_s, cycle, "fault", str(cause)))

    @property
    def last_fault(self) -> Fault | None:
        """The newest fault of the run, cleared or not (what the run's result reports)."""
        return self.faults[-1] if self.faults else None

    def commit(self, cycle: int, t_s: float, y_m: float, ref: RefSample) -> int:
        """Apply the pending requests between read and update: stop, reset, reference, switch,
        arm. A new reference is sampled into `ref`; the flags (SEED, RESET_CHECKS) say what the
        loop is to do with its controllers and checks."""
        self.pending = False
        if self._stop:
            self._commit_stop(cycle)
            return 0
        flags = 0
        if self._reset is not None:
            flags |= self._commit_reset(cycle, t_s, y_m, ref)
        if self._reference is not None:
            self._commit_reference(cycle, t_s, y_m, ref)
        if self._switch is not None:
            flags |= self._commit_switch(cycle, t_s, y_m)
        if self._arm:
            flags |= self._commit_arm(cycle, t_s, y_m)
        return flags

    def _commit_stop(self, cycle: int) -> None:
        self.state = STOPPING
        for slot in ("_reset", "_reference", "_switch"):
            req = getattr(self, slot)
            if req is not None:
                setattr(self, slot, None)
                self._answer(req, cycle, "the loop is stopping")

    def _commit_reset(self, cycle: int, t_s: float, y_m: float, ref: RefSample) -> int:
        req = self._reset
        self._reset = None
        if self.state != FAULT:
            self._answer(req, cycle, f"not in fault (state {STATE_NAMES[self.state]})")
        elif not math.isfinite(y_m):
            self._answer(req, cycle, f"no valid position feedback: the fault stays latched ({self.latched})")
        elif not self._frozen_moved:
            self._answer(req, cycle, f"the encoder still reads {self._frozen_y * 1e3:.4g} mm, as when the "
                              f"fault latched: the cause persists, the fault stays latched ({self.latched}); "
                              "the reading must change first (encoder repaired, the piston moved)")
        elif self.healthy_cycles < self.reset_healthy_cycles:
            self._answer(req, cycle, f"the feedback has been healthy for {self.healthy_cycles} of the "
                              f"{self.reset_healthy_cycles} cycles a reset needs (last: {self.last_cause}): "
                              f"the fault stays latched ({self.latched})")
        else:
            self._begin_reference(req.payload, t_s, y_m, ref)
            self.latched = None
            self.state = CONFIGURED
            self._arm = True
            self.events.put(Event(t_s, cycle, "reset", "fault cleared by request"))
            self._answer(req, cycle)
            return RESET_CHECKS
        return 0

    def _commit_reference(self, cycle: int, t_s: float, y_m: float, ref: RefSample) -> None:
        req = self._reference
        self._reference = None
        # From the reference being tracked; when not yet tracking, from where the piston is.
        tracking = self.state == ARMED or self.state == RUNNING
        x_from = ref.x_m if tracking else y_m
        if math.isfinite(x_from):
            self._begin_reference(req.payload, t_s, x_from, ref)
            if req.on_commit is not None:
                req.on_commit(t_s)
            self.events.put(Event(t_s, cycle, "reference", req.payload.label))
            self._answer(req, cycle)
        else:
            self._answer(req, cycle, "no valid position to start the reference from")

    def _commit_switch(self, cycle: int, t_s: float, y_m: float) -> int:
        req = self._switch
        self._switch = None
        new = req.payload
        old = self.controller
        self._activate(new)
        self.switches += 1
        self.fallback_info = None
        self.runaway_code = 0
        if self.runaway is not None:
            self.runaway.restart()
        self.events.put(Event(t_s, cycle, "switch", f"{old.name} -> {new.name}"))
        self._answer(req, cycle)
        # Bumpless: the loop seeds it from the measurement, the reference and the current applied.
        return SEED if math.isfinite(y_m) else 0

    def _commit_arm(self, cycle: int, t_s: float, y_m: float) -> int:
        self._arm = False
        if self.state == CONFIGURED and math.isfinite(y_m):
            if self.runaway is not None:
                self.runaway.reset()
            self.state = ARMED
            self.events.put(Event(t_s, cycle, "arm", self.controller.name))
            return SEED
        return 0

    def _begin_reference(self, program: ReferenceProgram, t_s: float, x_from_m: float,
                         ref: RefSample) -> None:
        program.begin(t_s, x_from_m)
        self.reference = program
        program.sample(t_s, ref)

    def fallback_for(self, cause: Cause, cycle: int, t_s: float) -> Controller | None:
        """The active controller failed or ran away (`cause`): the fallback the loop is to hand
        over to, or None when there is none to take over (none configured, the one that failed
        is the fallback, or it ran away and the fallback is of its kind, which would run away
        the same way): the loop then latches `unrecovered(cause)`."""
        failed = self.controller
        runaway = cause.code == RUNAWAY
        if runaway and self.first_runaway is None:
            self.first_runaway = {"cause": str(cause), "cycle": cycle, "t_s": t_s, "controller": failed.name}
        fallback = self.fallback
        if fallback is None or fallback is failed or (runaway and fallback.name == failed.name):
            return None
        return fallback

    def handed_over(self, fallback: Controller, cause: Cause, cycle: int, t_s: float,
                    runaway_code: int = 0) -> None:
        """The fallback took over (its first command was finite): it is the active controller."""
        failed = self.controller
        self._activate(fallback)
        self.fallbacks += 1
        self.fallback_info = {"controller": fallback.name, "replaced": failed.name, "cause": str(cause),
                              "cycle": cycle, "t_s": t_s}
        self.runaway_code = runaway_code
        if self.runaway is not None:
            self.runaway.restart()
        self.events.put(Event(t_s, cycle, "fallback", f"{cause}; replaced by {fallback.name}"))

    def unrecovered(self, cause: Cause) -> Cause:
        """The fault to latch when no fallback took over from `cause`."""
        fallback, failed = self.fallback, self.controller
        if fallback is not None and (fallback is failed or (cause.code == RUNAWAY and fallback.name == failed.name)):
            return Cause(cause.code, f"{cause.detail} (the fallback itself; no other fallback)")
        return cause
