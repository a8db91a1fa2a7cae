"""Package data: where the shipped configs and scenarios are, and a shipped file found by name."""

from __future__ import annotations

from pathlib import Path

from rtctl.core.schema import ConfigError

__all__ = ["configs_dir", "shipped", "resolve_config_path", "resolve_extends", "extends_reference",
           "default_config_path"]


def configs_dir() -> Path:
    """The shipped configs: the `rtctl.configs` package data (`configs/` in a source checkout)."""
    from importlib.resources import files

    d = files("rtctl.configs")
    if not isinstance(d, Path):  # e.g. a zip import: the loaders need real files
        raise ConfigError(f"the shipped configs ({d}) are not on the file system; give --config FILE")
    return d


def shipped(directory: Path, name: str | Path) -> Path | None:
    """`directory/name` (or `name.yaml`) when `name` is a bare file name and that file exists."""
    p = Path(name)
    if p.name != str(name) or p.name in ("", ".", ".."):
        return None
    for candidate in (directory / p.name, directory / f"{p.name}.yaml"):
        if candidate.is_file():
            return candidate
    return None


def resolve_config_path(path: str | Path) -> Path:
    """The user's file when it exists (relative to the cwd), else a shipped config of that
    name, else `path` itself (which then fails with "file not found")."""
    p = Path(path)
    if p.exists():
        return p
    return shipped(configs_dir(), p) or p


def resolve_extends(config: Path, name: str) -> Path | None:
    """The file a config's `extends: name` means: `name` relative to the config's directory
    when that file exists and is not the config itself, else the shipped config of that name
    (as `--config` finds it); None when neither exists."""
    local = config.parent / name
    if local.is_file() and local.resolve() != config.resolve():
        return local.resolve()
    found = shipped(configs_dir(), name)
    return found.resolve() if found is not None else None


def extends_reference(base: Path, config_dir: Path) -> str:
    """What a config written in `config_dir` puts in `extends:` to mean `base`: a shipped
    config by its name (stable across reinstalls of the package), unless a file of that name
    in `config_dir` would be found first; any other file by its path relative to `config_dir`."""
    import os

    base = base.resolve()
    if base.parent == configs_dir().resolve() and resolve_extends(config_dir / "x", base.name) == base:
        return base.name
    return os.path.relpath(base, config_dir.resolve())


def default_config_path() -> Path:
    return configs_dir() / "testbed.yaml"
