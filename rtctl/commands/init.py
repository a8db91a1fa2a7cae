"""`rtctl init RIG.yaml`: a rig's own config, started from a shipped one."""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.commands.common import add_overwrite_arg

STARTS = ("serial-dsp", "can-dsp", "testbed")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("init", help="write a rig's own config from a shipped one (serial-dsp, can-dsp, testbed)",
                       description="Write RIG.yaml, a config of the rig's own to edit (port, node id) and "
                                   "to let `rtctl commission` fill in. By default it is the shipped "
                                   "config's text, whose `extends:` names a shipped config by name "
                                   "(found inside the installed package, so it survives a reinstall); "
                                   "--self-contained writes every value instead, with no extends:.")
    p.add_argument("rig", metavar="RIG.yaml", help="the config to write")
    p.add_argument("--from", dest="start", choices=STARTS, default="serial-dsp",
                   help="the shipped config to start from")
    p.add_argument("--self-contained", action="store_true",
                   help="write every value (the shipped chain merged), with no extends:")
    add_overwrite_arg(p, "RIG.yaml")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl import __version__
    from rtctl.commands.common import check_output_file
    from rtctl.config import configs_dir, load_config

    path = check_output_file(args.rig, "RIG.yaml", args.overwrite)
    if path.suffix not in (".yaml", ".yml"):
        from rtctl.core.schema import ConfigError
        raise ConfigError(f"RIG.yaml {path}: name it .yaml (rtctl reads configs as YAML)")
    source = configs_dir() / f"{args.start}.yaml"
    how = "every value merged" if args.self_contained else "its text"
    header = (f"# The rig's config, written by `rtctl init --from {args.start}` (rtctl {__version__}): {how}.\n"
              "# Set the driver's port (serial) or interface/channel/node_id (CAN), then `rtctl commission`.\n")
    text = _merged_text(source) if args.self_contained else source.read_text(encoding="utf-8")
    _write(path, header + text)
    config = load_config(path)   # what was written loads: a bug here is not the user's
    print(f"wrote {path} (from {args.start}, {config.loop.rate_hz:g} Hz, driver: {config.driver.name})")
    return 0


def _merged_text(source: Path) -> str:
    """The shipped config with its extends: chain merged, as YAML (comments are the shipped files')."""
    import yaml

    from rtctl.config import load_config_data

    data = load_config_data(source, (source.resolve(),))
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=100)


def _write(path: Path, text: str) -> None:
    """Create (or replace, the overwrite check passed) `path` without following a symbolic link."""
    import os

    from rtctl.core.schema import ConfigError

    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        raise ConfigError(f"RIG.yaml {path}: cannot write: {exc.strerror or exc}") from None
