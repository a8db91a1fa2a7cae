"""Reading a config file: the file, on top of the file its `extends:` key names."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rtctl.config.sections import Config, parse_config
from rtctl.core.resources import resolve_config_path, resolve_extends
from rtctl.core.schema import ConfigError, load_yaml, short_repr

__all__ = ["load_config", "load_config_data"]


def _merge(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """`overlay` on top of `base`: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


MAX_EXTENDS_DEPTH = 8
"""Files a config may stack with `extends:` (the shipped ones stack two; an identify overlay
on a rig's config on the test bed's, three). With each file at most MAX_YAML_BYTES, the
merge's cost is bounded too."""


def load_config_data(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The file's mapping, on top of the file its `extends:` key names (relative to it, else a
    shipped config of that name)."""
    data = dict(load_yaml(path))
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: extends: must be a file name, got {short_repr(parent)}")
    if len(seen) >= MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{path}: extends: more than {MAX_EXTENDS_DEPTH} files stacked")
    local = path.parent / parent
    if local.exists() and not local.is_file():
        raise ConfigError(f"{path}: extends: {parent}: not a regular file")
    base_path = resolve_extends(path, parent)
    if base_path is None:
        raise ConfigError(f"{path}: extends: {parent}: file not found (neither beside the config nor a "
                          f"shipped config: rtctl list configs)")
    if base_path in seen:
        raise ConfigError(f"{path}: extends: {parent} includes itself")
    return _merge(load_config_data(base_path, (*seen, base_path)), data)


def load_config(path: str | Path) -> Config:
    """Load and validate a config file (and the file it `extends:`, if any).

    `path` is a file, or the name of a shipped config (`can-dsp.yaml`, `can-dsp`) when no
    such file exists where it points: see `rtctl.core.resources.resolve_config_path`.
    """
    p = resolve_config_path(path)
    return parse_config(load_config_data(p, (p.resolve(),)), str(p))
