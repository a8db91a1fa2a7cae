"""The daemon's control requests (served in the control-socket thread): validated here, then
posted to the supervisor, which the loop commits at its next cycle."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from rtctl.daemon.control_socket import RequestError
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.controllers.base import Controller
from rtctl.daemon.status import daemon_status
from rtctl.core.schema import ConfigError
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime.supervisor import FAULT, STATE_NAMES, STOPPING

if TYPE_CHECKING:
    from rtctl.config import DaemonConfig
    from rtctl.runtime.supervisor import Supervisor

COMMANDS = ("status", "switch", "reference", "stop", "reset")


class ControlRequests:
    """`handle` for rtctl.daemon.service.Daemon: status, switch, reference (the daemon's `_reference`),
    stop, reset. Malformed or refused requests raise RequestError (one line)."""

    supervisor: Supervisor
    cfg: DaemonConfig
    available: dict[str, tuple[str, ...]]
    unavailable: dict[str, str]

    if TYPE_CHECKING:   # the Daemon's
        def make_controller(self, name: str) -> Controller: ...

        def _reference(self, req: Mapping[str, Any]) -> dict[str, Any]: ...

    def handle(self, req: Mapping[str, Any]) -> dict[str, Any]:
        """Validate and serve one request; RequestError for anything malformed or refused."""
        cmd = req["cmd"]
        if cmd == "status":
            _only(req, ())
            return self.status()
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

    def _wait(self, request: Any, what: str) -> None:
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
        if not isinstance(name, str) or name not in CONTROLLER_NAMES:
            raise RequestError(f'switch: "controller" must be one of {", ".join(CONTROLLER_NAMES)}; got {name!r}')
        if name not in self.available:
            raise RequestError(f"switch: {name} is not available: {self.unavailable.get(name, '')}")
        self._check_live()
        try:
            ctl = self.make_controller(name)  # built here, not in the loop
        except (ConfigError, ValueError) as exc:
            raise RequestError(f"switch: cannot build {name}: {exc}") from None
        req = self.supervisor.request_switch(ctl)
        self._wait(req, "switch")
        return {"controller": name, "cycle": req.cycle}

    def _reset(self) -> dict[str, Any]:
        sup = self.supervisor
        if sup.state != FAULT:
            raise RequestError(f"reset: not in fault (state {STATE_NAMES[sup.state]})")
        cleared = str(sup.latched)
        r = sup.request_reset(ReferenceProgram(None, self.cfg.setpoint_speed_m_s))
        self._wait(r, "reset")
        return {"state": STATE_NAMES[sup.state], "cleared": cleared, "cycle": r.cycle}

    def status(self) -> dict[str, Any]:
        return daemon_status(self)  # type: ignore[arg-type] - a Daemon


def _only(req: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in req:
        if key != "cmd" and key not in allowed:
            raise RequestError(f"{req['cmd']}: unknown key {key!r}"
                               + (f"; allowed: {', '.join(allowed)}" if allowed else ""))
