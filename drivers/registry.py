"""Driver backends registered by name and imported lazily (python-can style)."""

from __future__ import annotations

import importlib
import inspect
import math
from typing import Any

from rtctl.drivers.base import Driver, DriverInitError

# name -> (module, class). Only the chosen backend's module (and its dependency) is imported.
BACKENDS: dict[str, tuple[str, str]] = {
    "loopback": ("rtctl.drivers.backends.loopback", "LoopbackDriver"),
    "serial": ("rtctl.drivers.backends.serial_driver", "SerialDriver"),
    "can": ("rtctl.drivers.backends.can_driver", "CanDriver"),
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


class DriverOptionError(DriverInitError):
    """An option of a `driver:` section is unknown or out of range; `key` names it."""

    def __init__(self, key: str | None, message: str) -> None:
        super().__init__(message)
        self.key = key


def check_options(name: str, options: dict[str, Any]) -> None:
    """Check a backend's options as the config gives them, opening nothing: names and
    required ones against its __init__ (a port given on the command line may complete
    them later, so a missing one is not an error here), numbers against its OPTION_RANGES,
    then the backend's own checks by building (never opening) it when all are present.
    DriverOptionError names the offending key."""
    cls = driver_class(name)
    if name == "loopback":  # the daemon builds the loopback plant from the config itself
        for key in options:
            raise DriverOptionError(key, "unknown option (the loopback driver takes none)")
        return
    params = inspect.signature(cls.__init__).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for key, value in options.items():
        if key not in params or key == "self":
            if not (takes_any and key.startswith("bus_")):
                known = sorted(k for k in params if k != "self" and params[k].kind is not inspect.Parameter.VAR_KEYWORD)
                raise DriverOptionError(key, f"unknown option; {name} takes {', '.join(known)}"
                                        + (" and bus_* (passed to the bus)" if takes_any else ""))
        bounds = cls.OPTION_RANGES.get(key)
        if bounds is not None and value is not None:
            lo, hi = bounds
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DriverOptionError(key, f"must be a number, got {value!r}")
            if not lo <= value <= hi:
                raise DriverOptionError(key, f"must lie within {lo:g}..{hi:g}, got {value:g}")
    missing = [k for k, p in params.items() if k != "self" and p.default is inspect.Parameter.empty
               and p.kind is not inspect.Parameter.VAR_KEYWORD and k not in options]
    if missing:
        return
    try:
        cls(**options)
    except DriverInitError as exc:
        msg = str(exc)
        head, _, rest = msg.partition(": ")
        key = next((k for k in options if rest.startswith(k + " ")), None)
        raise DriverOptionError(key, rest if key is not None else msg) from None
