"""The daemon's control requests (served in the control-socket thread): validated here, then
posted to the supervisor, which the loop commits at its next cycle."""

from __future__ import annotations

import math
from collections.abc import Mapping
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

from rtctl.core.params import DisturbanceParams
from rtctl.core.schema import ConfigError
from rtctl.core.units import MM
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.daemon.control_socket import RequestError
from rtctl.daemon.status import daemon_status
from rtctl.reference import RefSample
from rtctl.reference.program import ReferenceProgram
from rtctl.reference.scenario import make_reference  # imported here, not by the first request
from rtctl.daemon.scenario_reader import ScenarioReader, ScenarioReadError, read_scenario
from rtctl.runtime.supervisor import FAULT, STATE_NAMES, STOPPING, Request

if TYPE_CHECKING:
    from rtctl.daemon.parts import DaemonParts

COMMANDS = ("status", "switch", "reference", "stop", "reset")


class ControlRequests:
    """`handle` serves one request to `daemon`: status, switch, reference, stop, reset.
    Malformed or refused requests raise RequestError (one line)."""

    def __init__(self, daemon: DaemonParts) -> None:
        self.daemon = daemon
        self.supervisor = daemon.supervisor
        self.cfg = daemon.cfg
        self.reader = ScenarioReader()

    def handle(self, req: Mapping[str, Any]) -> dict[str, Any] | Future:
        """Validate and serve one request; RequestError for anything malformed or refused."""
        cmd = req["cmd"]
        if cmd == "status":
            _only(req, ())
            return daemon_status(self.daemon)
        if cmd == "switch":
            _only(req, ("controller",))
            return self._switch(req.get("controller"))
        if cmd == "reference":
            _only(req, ("position_mm", "scenario"))
            return self._reference(req)
        if cmd == "stop":
            _only(req, ())
            self.supervisor.request_stop()
            return {"state": STATE_NAMES[STOPPING]}
        if cmd == "reset":
            _only(req, ())
            return self._reset()
        raise RequestError(f"unknown cmd {cmd!r}; one of {', '.join(COMMANDS)}")

    def _wait(self, request: Request, what: str) -> None:
        if not request.wait(self.cfg.request_timeout_s):
            raise RequestError(f"{what}: the loop did not take the request within "
                               f"{self.cfg.request_timeout_s:g} s")
        if request.error is not None:
            raise RequestError(f"{what}: {request.error}")

    def _check_live(self) -> None:
        if self.supervisor.state == STOPPING or self.supervisor.stop_requested:
            raise RequestError("the daemon is stopping")

    def _check_not_faulted(self, what: str) -> None:
        sup = self.supervisor
        if sup.state == FAULT:
            raise RequestError(f"{what}: refused, the daemon is faulted ({sup.latched}); the valve stays at "
                               "the safe current until `rtctl ctl reset`")

    def _switch(self, name: Any) -> dict[str, Any]:
        d = self.daemon
        if not isinstance(name, str) or name not in CONTROLLER_NAMES:
            raise RequestError(f'switch: "controller" must be one of {", ".join(CONTROLLER_NAMES)}; got {name!r}')
        if name not in d.available:
            raise RequestError(f"switch: {name} is not available: {d.unavailable.get(name, '')}")
        self._check_live()
        try:
            ctl = d.make_controller(name)  # built here, not in the loop
        except (ConfigError, ValueError) as exc:
            raise RequestError(f"switch: cannot build {name}: {exc}") from None
        req = self.supervisor.request_switch(ctl)
        self._wait(req, "switch")
        return {"controller": name, "cycle": req.cycle}

    def _reference(self, req: Mapping[str, Any]) -> dict[str, Any] | Future:
        has_pos, has_scn = "position_mm" in req, "scenario" in req
        if has_pos == has_scn:
            raise RequestError('reference: give exactly one of "position_mm" or "scenario"')
        self._check_live()
        self._check_not_faulted("reference")
        if has_pos:
            return self._commit(self._set_point(req["position_mm"]), None)
        name = req["scenario"]
        if not isinstance(name, str) or not name:
            raise RequestError(f'reference: "scenario" must be a name or a path, got {name!r}')
        # read in a child process, waited for in the reader's thread: the server goes on
        # serving status and stop meanwhile
        pending = self.reader.submit(lambda: self._scenario_reference(name))
        if pending is None:
            raise RequestError("busy: another scenario is being read; try again when it is done")
        return pending

    def _scenario_reference(self, name: str) -> dict[str, Any]:
        """Read the scenario (off the loop's path), then commit its reference as a set-point's."""
        program, dist = self._scenario(name)
        # the daemon may have faulted or been stopped while the file was read
        self._check_live()
        self._check_not_faulted("reference")
        driver = self.daemon.driver

        def on_commit(t_s: float) -> None:
            # Runs in the loop at commit: a simulated device's force starts with the
            # scenario's reference (a real rig has its own water).
            driver.start_disturbance(dist, driver.feedback.device_time_s + program.move_s)
        return self._commit(program, on_commit)

    def _commit(self, program: ReferenceProgram, on_commit: Any) -> dict[str, Any]:
        r = self.supervisor.request_reference(program, on_commit)
        self._wait(r, "reference")
        return {"reference": program.label, "cycle": r.cycle, "move_s": program.move_s}

    def _set_point(self, x: Any) -> ReferenceProgram:
        stroke = self.daemon.stroke_m
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise RequestError(f'reference: "position_mm" must be a number, got {x!r}')
        if not 0.0 <= x * MM <= stroke:
            raise RequestError(f"reference: {x:g} mm is outside the stroke 0..{stroke / MM:g} mm")
        # inside a soft zone the output limits clip every current towards the end stop: the
        # set-point could never be reached, and an integrator would wind up against the clip
        lo, hi = self.daemon.config.safety.soft_stroke_min_m, self.daemon.config.safety.soft_stroke_max_m
        if not lo <= x * MM <= hi:
            raise RequestError(f"reference: {x:g} mm lies in a soft zone; the usable stroke is "
                               f"{lo / MM:g}..{hi / MM:g} mm (safety.soft_stroke_min_mm/max_mm)")
        return ReferenceProgram(x * MM, self.cfg.setpoint_speed_m_s)

    def _scenario(self, name: str) -> tuple[ReferenceProgram, DisturbanceParams]:
        """A scenario's reference after a min-snap lead-in, and its disturbance."""
        try:
            label, spec, dist = read_scenario(name, self.daemon.stroke_m)
            then = make_reference(spec, self.daemon.period_s)
        except (ScenarioReadError, ConfigError, ValueError) as exc:
            raise RequestError(f"reference: {exc}") from None
        start = RefSample()
        then.sample(0.0, start)
        program = ReferenceProgram(start.x_m, self.cfg.setpoint_speed_m_s, then, label=f"scenario {label}")
        return program, dist

    def _reset(self) -> dict[str, Any]:
        sup = self.supervisor
        if sup.state != FAULT:
            raise RequestError(f"reset: not in fault (state {STATE_NAMES[sup.state]})")
        cleared = str(sup.latched)
        r = sup.request_reset(ReferenceProgram(None, self.cfg.setpoint_speed_m_s))
        self._wait(r, "reset")
        return {"state": STATE_NAMES[sup.state], "cleared": cleared, "cycle": r.cycle}


def _only(req: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in req:
        if key != "cmd" and key not in allowed:
            raise RequestError(f"{req['cmd']}: unknown key {key!r}"
                               + (f"; allowed: {', '.join(allowed)}" if allowed else ""))
