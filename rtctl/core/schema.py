"""Strict reading of YAML mappings: every error is one line naming file, key and problem."""

from __future__ import annotations

import math
import os
import re
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from rtctl.core.text import exception_line

_MISSING: Any = object()


# No config, scenario or reference profile comes near this; a device or a FIFO is refused.
MAX_INPUT_FILE_BYTES = 4 * 1024 * 1024

MAX_YAML_BYTES = 256 * 1024
"""The largest YAML file read (config, scenario, overlay). The largest shipped one is 21 kB
(configs/testbed.yaml); a scenario is ~2 kB, long set-point lists belong in a profile CSV.
PyYAML's pure-Python parser reads ~110-150 kB/s on the 2-core test machine
(docs/daemon.md, "Limits"), so the largest accepted file costs ~2 s of parsing, not the 81 s a
1 MiB file took."""
MAX_YAML_NODES = MAX_YAML_BYTES // 2
"""The most nodes a YAML document may hold once its aliases are expanded. Without aliases a
file of MAX_YAML_BYTES holds at most this many (a one-character scalar and a separator
each), so the bound refuses only what aliases multiply beyond what the file could spell
out: the 578-byte "billion laughs" is refused after composing its few dozen nodes, before
anything walks, prints or merges the expansion."""


def expanded_size(node: yaml.Node, limit: int) -> int:
    """Nodes in the document under `node` with every alias expanded, counted up to `limit`
    (a value above it means "more"); each distinct node is visited once."""
    memo: dict[int, int] = {}

    def size(n: yaml.Node) -> int:
        key = id(n)
        if key not in memo:
            total = 1
            if isinstance(n, yaml.MappingNode):
                children = [c for pair in n.value for c in pair]
            elif isinstance(n, yaml.SequenceNode):
                children = n.value
            else:
                children = []
            for c in children:
                total += size(c)
                if total > limit:
                    break
            memo[key] = min(total, limit + 1)
        return memo[key]

    return size(node)


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads `7e8` and `7.0e8` as floats (YAML 1.2; PyYAML's 1.1 needs
    `7.0e+8`), and refuses a document whose aliases expand beyond MAX_YAML_NODES before it
    is constructed."""

    def compose_document(self) -> yaml.Node:
        node = super().compose_document()
        if node is not None and expanded_size(node, MAX_YAML_NODES) > MAX_YAML_NODES:
            raise _TooBig(f"more than {MAX_YAML_NODES} values once its aliases are expanded "
                          "(an alias bomb?)")
        return node


class _TooBig(Exception):
    """A YAML document over the size bound (load_yaml turns it into a ConfigError)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)$"""),
    list("-+0123456789"))


class ConfigError(Exception):
    """A config or scenario file is unusable; the message is the one line a user sees."""


def read_input_file(path: str | Path, max_bytes: int = MAX_INPUT_FILE_BYTES) -> str:
    """The UTF-8 text of a regular file of at most `max_bytes`; ConfigError (one line) otherwise.

    Opened non-blocking, so a FIFO cannot stall the caller, and checked with fstat before
    reading, so /dev/zero and the like are refused without reading a byte.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{p}: not a regular file")
        if st.st_size > max_bytes:
            raise ConfigError(f"{p}: {st.st_size} bytes, larger than the {max_bytes}-byte limit")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise ConfigError(f"{p}: larger than the {max_bytes}-byte limit")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: cannot read: not UTF-8 ({exc.reason} at byte {exc.start})") from None


def load_yaml(path: str | Path) -> Mapping[str, Any]:
    """Read a YAML file whose top level is a mapping."""
    p = Path(path)
    text = read_input_file(p, MAX_YAML_BYTES)
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except _TooBig as exc:
        raise ConfigError(f"{p}: {exc}") from None
    except (ValueError, RecursionError) as exc:  # a 5000-digit integer; nesting too deep
        raise ConfigError(f"{p}: invalid YAML: {exception_line(exc)}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or exception_line(exc)
        raise ConfigError(f"{p}: {where}invalid YAML: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p}: top level must be a mapping, not {type(data).__name__}")
    return data


def short_repr(value: Any, limit: int = 60) -> str:
    """repr of a value cut to `limit` characters (an error line names it, it does not dump it)."""
    try:
        text = repr(value)
    except ValueError:  # an integer too long for repr
        return f"an integer of more than {limit} digits"
    return text if len(text) <= limit else text[:limit - 3] + "..."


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
            raise self.error(name, f"must be a number, got {short_repr(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            value = math.inf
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
            raise self.error(name, f"must be an integer, got {short_repr(value)}")
        if ge is not None and value < ge:
            raise self.error(name, f"must be >= {ge}, got {short_repr(value)}")
        if le is not None and value > le:
            raise self.error(name, f"must be <= {le}, got {short_repr(value)}")
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {short_repr(value)}")
        return value

    def string(self, name: str, default: Any = _MISSING, *,
               choices: Iterable[str] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {short_repr(value)}")
        if choices is not None:
            options = tuple(choices)
            if value not in options:
                raise self.error(name, f"must be one of {', '.join(options)}; got {short_repr(value)}")
        return value

    def numbers(self, name: str, default: Any = _MISSING) -> list[float]:
        """A list of finite numbers."""
        value = self.raw(name, default)
        if not isinstance(value, list) or not value:
            raise self.error(name, f"must be a non-empty list of numbers, got {short_repr(value)}")
        out = []
        for i, item in enumerate(value):
            try:
                ok = not isinstance(item, bool) and isinstance(item, (int, float)) and math.isfinite(item)
            except OverflowError:
                ok = False
            if not ok:
                raise self.error(f"{name}[{i}]", f"must be a finite number, got {short_repr(item)}")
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
