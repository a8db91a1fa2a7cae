"""Driver backends registered by name and imported lazily (python-can style)."""

from __future__ import annotations

import importlib
from typing import Any

from rtctl.drivers.base import Driver, DriverInitError

# name -> (module, class). Only the chosen backend's module (and its dependency) is imported.
BACKENDS: dict[str, tuple[str, str]] = {
    "loopback": ("rtctl.drivers.loopback", "LoopbackDriver"),
    "serial": ("rtctl.drivers.serial_driver", "SerialDriver"),
    "can": ("rtctl.drivers.can_driver", "CanDriver"),
}
DRIVER_NAMES: tuple[str, ...] = tuple(BACKENDS)


def driver_class(name: str) -> type[Driver]:
    """The class registered under `name`; DriverInitError for an unknown name."""
    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        raise DriverInitError(f"unknown driver {name!r}; choose one of {', '.join(DRIVER_NAMES)}") from None
    return getattr(importlib.import_module(module_name), class_name)


def make_driver(name: str, **options: Any) -> Driver:
    """Instantiate the backend `name` with its options (from the config's `driver:` section)."""
    cls = driver_class(name)
    try:
        return cls(**options)
    except TypeError as exc:  # an unknown or missing option in the config's driver: section
        raise DriverInitError(f"driver {name!r}: {exc}".replace(f"{cls.__name__}.__init__() ", "")) from None
