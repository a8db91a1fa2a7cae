"""Writing commissioning results into the rig's own config, in place: a key's value is
replaced on its line (its comment becomes the result's), a missing key is added to its
section, a missing section appended. The user's other lines and comments stay as they were.
The file is replaced atomically and must load afterwards; else it is left unchanged."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

from rtctl.core.schema import ConfigError

_SECTION = re.compile(r"^([A-Za-z_][\w-]*):\s*(#.*)?$")
_TOP = re.compile(r"^[^\s#]")


def _block(lines: list[str], section: str) -> tuple[int, int] | None:
    """(header line, end) of a block-style top-level section; None if absent."""
    for i, line in enumerate(lines):
        m = _SECTION.match(line)
        if m and m.group(1) == section:
            end = i + 1
            while end < len(lines) and not _TOP.match(lines[end]):
                end += 1
            return i, end
        if line.startswith(f"{section}:"):
            raise ConfigError(f"{section}: written in flow style ({line.strip()!r}); write it as a block "
                              f"(one key per line) for rtctl commission to update it")
    return None


def _line(indent: str, key: str, value: object, comment: str) -> str:
    return f"{indent}{key}: {value!r}" + (f"   # {comment}" if comment else "")


def update_text(text: str, values: Mapping[tuple[str, str], object], comment: str) -> str:
    """`text` with each (section, key) set to its value (a number or a string)."""
    lines = text.splitlines()
    for (section, key), value in values.items():
        where = _block(lines, section)
        if where is None:
            lines += [f"{section}:", _line("  ", key, value, comment)]
            continue
        head, end = where
        keyed = re.compile(rf"^(\s+){re.escape(key)}:\s*")
        found = next((i for i in range(head + 1, end) if keyed.match(lines[i])), None)
        if found is not None:
            lines[found] = _line(keyed.match(lines[found]).group(1), key, value, comment)
        else:
            body = [ln for ln in lines[head + 1:end] if ln.strip() and not ln.lstrip().startswith("#")]
            indent = re.match(r"^(\s+)", body[0]).group(1) if body else "  "
            lines.insert(head + 1, _line(indent, key, value, comment))
    return "\n".join(lines) + "\n"


def update(path: Path, values: Mapping[tuple[str, str], object], comment: str) -> None:
    """Set the values in the config file `path`; ConfigError (file unchanged) if it would not load."""
    from rtctl.config import check_config, load_config

    old = path.read_text(encoding="utf-8")
    new = update_text(old, values, comment)
    tmp = path.with_name(f".{path.name}.commission-{os.getpid()}")
    tmp.write_text(new, encoding="utf-8")
    try:
        check_config(load_config(tmp))
    except ConfigError as exc:
        tmp.unlink()
        raise ConfigError(f"{path}: the commissioning result would not load ({exc}); file unchanged") from None
    os.chmod(tmp, path.stat().st_mode & 0o777)
    os.replace(tmp, path)
