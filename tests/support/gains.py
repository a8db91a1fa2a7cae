"""Controller gains from a plain mapping, the way the config parses a `controllers.<name>` section."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rtctl.controllers import Gains, parse_controller_section
from rtctl.controllers.observer_gains import ObserverGains
from rtctl.core.schema import Reader


def parse_gains(name: str, section: Mapping[str, Any]) -> Gains:
    """`controllers.<name>` as the config reads it (ConfigError names the key)."""
    return parse_controller_section(name, Reader("<test>", section, f"controllers.{name}"))


def parse_observer(section: Mapping[str, Any]) -> ObserverGains:
    """An `observer:` section as the SMC's parser reads it."""
    return ObserverGains.from_reader(Reader("<test>", section, "observer"))
