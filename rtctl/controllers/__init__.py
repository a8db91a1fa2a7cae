"""Controller registry: config parsing and construction by name."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rtctl.controllers.base import Controller
from rtctl.schema import ConfigError, Reader

if TYPE_CHECKING:
    from rtctl.config import Config

CONTROLLER_NAMES: tuple[str, ...] = ("pid", "smc-sob", "smc-sdob")


def parse_controller_section(name: str, r: Reader) -> Any:
    """Validate one `controllers.<name>` section into that controller's frozen gains object."""
    if name == "pid":
        from rtctl.controllers.pid import parse_pid_gains
        return parse_pid_gains(r)
    if name in ("smc-sob", "smc-sdob"):
        from rtctl.controllers.smc import parse_smc_gains
        return parse_smc_gains(name, r)
    raise r.error(None, f"unknown controller; choose one of {', '.join(CONTROLLER_NAMES)}")


def make_controller(name: str, config: "Config", dt_s: float) -> Controller:
    """Build controller `name` from its gains in `config`, designed on the nominal model."""
    if name not in CONTROLLER_NAMES:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    if name not in config.controllers:
        raise ConfigError(f"{config.source}: controllers.{name}: missing (no gains configured)")
    gains = config.controllers[name]
    limit = config.limits.current_limit_a
    if name == "pid":
        from rtctl.controllers.pid import PID
        return PID.from_gains(gains, config.model, limit)
    from rtctl.controllers.smc import make_smc
    return make_smc(name, config.model, gains, dt_s, limit)


def term_names_of(name: str) -> tuple[str, ...]:
    """The per-cycle terms controller `name` reports (its class's `term_names`), unbuilt."""
    if name == "pid":
        from rtctl.controllers.pid import PID
        return PID.term_names
    from rtctl.controllers.smc import SmcSDOb, SmcSOb
    if name not in CONTROLLER_NAMES:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    return (SmcSOb if name == "smc-sob" else SmcSDOb).term_names


def all_term_names() -> tuple[str, ...]:
    """The union of every controller's terms, in CONTROLLER_NAMES order: the log's term columns."""
    names: list[str] = []
    for n in CONTROLLER_NAMES:
        names.extend(t for t in term_names_of(n) if t not in names)
    return tuple(names)
