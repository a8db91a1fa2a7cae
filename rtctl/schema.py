"""Strict reading of YAML mappings: every error is one line naming file, key and problem."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

_MISSING: Any = object()


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads `7e8` and `7.0e8` as floats (YAML 1.2; PyYAML's 1.1 needs `7.0e+8`)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)$"""),
    list("-+0123456789"))


class ConfigError(Exception):
    """A config or scenario file is unusable; the message is the one line a user sees."""


def load_yaml(path: str | Path) -> Mapping[str, Any]:
    """Read a YAML file whose top level is a mapping."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{p}: {where}invalid YAML: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p}: top level must be a mapping, not {type(data).__name__}")
    return data


class Reader:
    """Typed access to one mapping of a file; `done()` rejects keys nobody asked for."""

    def __init__(self, file: str | Path, data: Any, prefix: str = "") -> None:
        self.file = str(file)
        self.prefix = prefix
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise self.error(None, f"must be a mapping, not {type(data).__name__}")
        self.data: Mapping[str, Any] = data
        self._used: set[str] = set()

    def key(self, name: str | None) -> str:
        if name is None:
            return self.prefix or "(top level)"
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str | None, what: str) -> ConfigError:
        return ConfigError(f"{self.file}: {self.key(name)}: {what}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._used.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise self.error(name, "missing")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = _MISSING, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, lt: float | None = None) -> float:
        """A finite real number within the given bounds."""
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite, got {value}")
        for bound, ok, word in ((gt, lambda b: value > b, ">"), (ge, lambda b: value >= b, ">="),
                                (le, lambda b: value <= b, "<="), (lt, lambda b: value < b, "<")):
            if bound is not None and not ok(bound):
                raise self.error(name, f"must be {word} {bound:g}, got {value:g}")
        return value

    def integer(self, name: str, default: Any = _MISSING, *, ge: int | None = None,
                le: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {value!r}")
        if ge is not None and value < ge:
            raise self.error(name, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            raise self.error(name, f"must be <= {le}, got {value}")
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {value!r}")
        return value

    def string(self, name: str, default: Any = _MISSING, *,
               choices: Iterable[str] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {value!r}")
        if choices is not None:
            options = tuple(choices)
            if value not in options:
                raise self.error(name, f"must be one of {', '.join(options)}; got {value!r}")
        return value

    def numbers(self, name: str, default: Any = _MISSING) -> list[float]:
        """A list of finite numbers."""
        value = self.raw(name, default)
        if not isinstance(value, list) or not value:
            raise self.error(name, f"must be a non-empty list of numbers, got {value!r}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise self.error(f"{name}[{i}]", f"must be a finite number, got {item!r}")
            out.append(float(item))
        return out

    def section(self, name: str, *, required: bool = False) -> "Reader":
        value = self.raw(name, _MISSING if required else None)
        return Reader(self.file, value, self.key(name))

    def done(self) -> None:
        """Raise on the first key that no reader consumed (typos must not pass silently)."""
        for name in self.data:
            if name not in self._used:
                raise self.error(str(name), "unknown key")
