"""Driver backends registered by name and imported lazily (python-can style)."""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Mapping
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


def make_driver(name: str, run: Mapping[str, Any] | None = None, **options: Any) -> Driver:
    """Instantiate the backend `name` with its options (from the config's `driver:` section)
    and, of what the run knows (`run`: the period, the plant, ...), the arguments the backend
    takes from it (its RUN_OPTIONS; a backend of a real link takes none)."""
    cls = driver_class(name)
    kwargs = {k: v for k, v in run.items() if k in cls.RUN_OPTIONS} if run else {}
    kwargs.update(options)
    try:
        return cls(**kwargs)
    except TypeError as exc:  # an unknown or missing option in the config's driver: section
        raise DriverInitError(f"driver {name!r}: {exc}".replace(f"{cls.__name__}.__init__() ", "")) from None


class DriverOptionError(DriverInitError):
    """An option of a `driver:` section is unknown or out of range; `key` names it."""

    def __init__(self, key: str | None, message: str) -> None:
        super().__init__(message)
        self.key = key


def check_options(name: str, options: dict[str, Any]) -> None:
    """Check a backend's options as the config gives them, opening nothing: names and
    required ones against its __init__ less its RUN_OPTIONS (a port given on the command
    line may complete them later, so a missing one is not an error here), numbers against
    its OPTION_RANGES, then the backend's own checks by building (never opening) it when
    all are present (so never one that needs arguments from the run: the loopback).
    DriverOptionError names the offending key."""
    cls = driver_class(name)
    params = inspect.signature(cls.__init__).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    known = sorted(k for k, p in params.items() if k != "self" and k not in cls.RUN_OPTIONS
                   and p.kind is not inspect.Parameter.VAR_KEYWORD)
    for key, value in options.items():
        if key not in params or key == "self" or key in cls.RUN_OPTIONS:
            if not (takes_any and key.startswith("bus_")):
                what = "given by the run, not an option" if key in cls.RUN_OPTIONS else "unknown option"
                raise DriverOptionError(key, f"{what}; {name} takes {', '.join(known) or 'none'}"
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
