"""Controller registry: the `controllers:` section's gains and construction by name.

Each controller module owns its gains type and their parser (pid.PIDGains, smc.SmcConfig);
the config (rtctl.config) holds the parsed section, `ControllersConfig`, and nothing here
imports the config.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

from rtctl.controllers.base import Controller
from rtctl.core.schema import ConfigError, Reader

if TYPE_CHECKING:
    from rtctl.controllers.pid import PIDGains
    from rtctl.controllers.smc import SmcConfig
    from rtctl.core.params import HydraulicParams

CONTROLLER_NAMES: tuple[str, ...] = ("pid", "smc-sob", "smc-sdob")
_FIELDS = {"pid": "pid", "smc-sob": "smc_sob", "smc-sdob": "smc_sdob"}   # name -> attribute

Gains = Union["PIDGains", "SmcConfig"]


def controller_id(name: str) -> int:
    """Index of a controller in CONTROLLER_NAMES (the telemetry's ctl_id), -1 if unknown."""
    return CONTROLLER_NAMES.index(name) if name in CONTROLLER_NAMES else -1


def _unknown(name: str) -> str:
    return f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}"


@dataclass(frozen=True, slots=True)
class ControllersConfig(Mapping[str, Gains]):
    """The `controllers:` section: each controller's gains, None where none are configured.

    Also a read-only mapping from the configured controllers' names (CONTROLLER_NAMES order)
    to their gains. `source` is the config file, for the error that names a missing section.
    """

    source: str = "<config>"
    pid: PIDGains | None = None
    smc_sob: SmcConfig | None = None
    smc_sdob: SmcConfig | None = None

    def __getitem__(self, name: str) -> Gains:
        gains = getattr(self, _FIELDS[name]) if name in _FIELDS else None
        if gains is None:
            raise KeyError(name)
        return gains

    def __iter__(self) -> Iterator[str]:
        return (n for n in CONTROLLER_NAMES if getattr(self, _FIELDS[n]) is not None)

    def __len__(self) -> int:
        return sum(1 for _ in self)


def parse_controller_section(name: str, r: Reader) -> Gains:
    """Validate one `controllers.<name>` section into that controller's frozen gains object."""
    kind = KINDS.get(name)
    if kind is None:
        raise r.error(None, f"unknown controller; choose one of {', '.join(CONTROLLER_NAMES)}")
    return kind.parse(name, r)


def parse_controllers(r: Reader, parsed: object = None) -> ControllersConfig:
    """The `controllers:` section: one entry per controller, each that controller's gains."""
    gains = {_FIELDS.get(name, name): parse_controller_section(name, r.section(name)) for name in list(r.data)}
    return ControllersConfig(source=r.file, **gains)


def make_controller(name: str, controllers: ControllersConfig, model: HydraulicParams, dt_s: float,
                    current_limit_a: float) -> Controller:
    """Build controller `name` from its gains, designed on the nominal `model`, for the loop
    period `dt_s` and the loop's current limit."""
    kind = KINDS.get(name)
    if kind is None:
        raise ConfigError(_unknown(name))
    if name not in controllers:
        raise ConfigError(f"{controllers.source}: controllers.{name}: missing (no gains configured)")
    return kind.build(name, controllers[name], model, dt_s, current_limit_a)


def term_names_of(name: str) -> tuple[str, ...]:
    """The per-cycle terms controller `name` reports (its class's `term_names`), unbuilt."""
    kind = KINDS.get(name)
    if kind is None:
        raise ConfigError(_unknown(name))
    return kind.term_names


@dataclass(frozen=True, slots=True)
class ControllerKind:
    """How one controller of CONTROLLER_NAMES is parsed from its section, built, and logged."""

    parse: Callable[[str, Reader], Gains]
    build: Callable[[str, Gains, HydraulicParams, float, float], Controller]
    term_names: tuple[str, ...]


# The laws' modules import nothing of this package's own namespace, so they load here, after it.
from rtctl.controllers.pid import PID, parse_pid_gains  # noqa: E402
from rtctl.controllers.smc import SmcSDOb, SmcSOb, make_smc, parse_smc_gains  # noqa: E402



def _build_smc(name: str, gains: Gains, model: HydraulicParams, dt_s: float, limit_a: float) -> Controller:
    return make_smc(name, model, gains, dt_s, limit_a)


KINDS: dict[str, ControllerKind] = {
    "pid": ControllerKind(lambda name, r: parse_pid_gains(r),
                          lambda name, gains, model, dt_s, limit_a: PID.from_gains(gains, model, limit_a),
                          PID.term_names),
    "smc-sob": ControllerKind(parse_smc_gains, _build_smc, SmcSOb.term_names),
    "smc-sdob": ControllerKind(parse_smc_gains, _build_smc, SmcSDOb.term_names),
}
assert tuple(KINDS) == CONTROLLER_NAMES
