"""The table of config sections, and `Config`: each section parsed once into a frozen object.

A section's parser reads its own keys and may read the sections parsed before it (the
table's order): the plant is checked against the loop period, the model falls back to the
plant, safety and daemon bounds come from the model's stroke, the current limit and the
loop period. `parse_config` runs the table; `rtctl check-config` runs it and each
section's `check` (what a run would build from it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from rtctl.config.basic import (DriverConfig, LimitsConfig, LoopConfig, parse_driver, parse_encoder,
                                parse_limits, parse_loop)
from rtctl.config.daemon import DaemonConfig, parse_daemon
from rtctl.config.envelope import OperatingEnvelope, check_envelope, parse_envelope
from rtctl.config.hydraulics import parse_model, parse_plant
from rtctl.config.parsed import Parsed
from rtctl.config.safety import SafetyConfig, parse_safety
from rtctl.config.telemetry import TelemetryConfig, parse_telemetry
from rtctl.config.uncertainty import UncertaintySet, parse_uncertainty
from rtctl.controllers import ControllersConfig, make_controller, parse_controllers
from rtctl.core.params import EncoderParams, HydraulicParams
from rtctl.core.schema import Reader

__all__ = ["Section", "SECTIONS", "Config", "parse_config", "check_config"]


@dataclass(frozen=True, slots=True)
class Config:
    """A whole config file in SI: one typed field per section of SECTIONS."""

    source: str
    loop: LoopConfig
    plant: HydraulicParams         # the simulated truth
    model: HydraulicParams         # the controllers' nominal model
    limits: LimitsConfig
    encoder: EncoderParams
    controllers: ControllersConfig  # each controller's frozen gains
    driver: DriverConfig
    uncertainty: UncertaintySet    # how far the real rig may differ from `plant`
    envelope: OperatingEnvelope    # what the rig, the host and the helmsman may do that is no fault
    safety: SafetyConfig
    daemon: DaemonConfig
    telemetry: TelemetryConfig
    # the file's mapping as read (after `extends:`), for writing derived configs
    raw: Mapping[str, Any] = field(repr=False, default_factory=dict)


def _build_controllers(config: Config) -> None:
    """Every configured controller built as a run builds it (a gain the law refuses)."""
    for name in config.controllers:
        make_controller(name, config.controllers, config.model, config.loop.period_s,
                        config.limits.current_limit_a)


def _check_envelope(config: Config) -> None:
    check_envelope(config.loop.rate_hz, config.envelope, config.source)


@dataclass(frozen=True, slots=True)
class Section:
    """One top-level key of a config file: its parser and whether the file must give it."""

    name: str
    parse: Callable[[Reader, Parsed], Any]
    required: bool = False
    why: str = ""        # said when a required section is missing
    check: Callable[[Config], None] | None = None   # beyond parsing: what a run would build

    def read(self, top: Reader, parsed: Parsed) -> Any:
        if self.required and not top.has(self.name):
            raise top.error(self.name, f"missing ({self.why})" if self.why else "missing")
        return self.parse(top.section(self.name), parsed)


# In parsing order: a section's parser reads only the sections above it.
SECTIONS: tuple[Section, ...] = (
    Section("loop", parse_loop, required=True),
    Section("plant", parse_plant, required=True),
    Section("model", parse_model),
    Section("limits", parse_limits, required=True),
    Section("encoder", parse_encoder, required=True),
    Section("controllers", parse_controllers, required=True, check=_build_controllers),
    Section("driver", parse_driver),
    Section("uncertainty", parse_uncertainty),
    Section("envelope", parse_envelope, check=_check_envelope),
    Section("safety", parse_safety, required=True, why="the limits and checks of the control loop"),
    Section("daemon", parse_daemon),
    Section("telemetry", parse_telemetry),
)
if [s.name for s in SECTIONS] != [f.name for f in fields(Config)][1:-1]:   # one list of sections
    raise ImportError("rtctl.config: SECTIONS and the fields of Config differ")


def parse_config(data: Mapping[str, Any], source: str) -> Config:
    """Validate a parsed YAML mapping, section by section, and convert it to SI."""
    top = Reader(source, data)
    parsed = Parsed(data)
    for section in SECTIONS:
        parsed.sections[section.name] = section.read(top, parsed)
    top.done()
    return Config(source=source, raw=MappingProxyType(dict(data)), **parsed.sections)


def check_config(config: Config) -> None:
    """What `rtctl check-config` adds to loading: each section's `check` (ConfigError, ValueError)."""
    for section in SECTIONS:
        if section.check is not None:
            section.check(config)
