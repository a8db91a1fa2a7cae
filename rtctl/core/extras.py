"""The optional parts of rtctl: which extra a tool needs, and the one line a user sees when
it is not installed (exit 2, before any work). The controller box installs none of them."""

from __future__ import annotations

import importlib

from rtctl.core.schema import ConfigError

# extra -> the modules it installs (pyproject.toml's [project.optional-dependencies])
EXTRAS = {"study": ("scipy", "threadpoolctl"), "dbc": ("cantools",), "plot": ("matplotlib",),
          "dask": ("distributed",), "completion": ("shtab",)}


def missing(extra: str) -> list[str]:
    """The modules of `extra` that cannot be imported here (imported: the command needs them next)."""
    gone = []
    for m in EXTRAS[extra]:
        try:
            importlib.import_module(m)
        except ImportError:
            gone.append(m)
    return gone


def require(extra: str, what: str) -> None:
    """ConfigError naming the extra when `what` (a command or an option) cannot run without it."""
    gone = missing(extra)
    if gone:
        raise ConfigError(f"{what} needs {', '.join(gone)}, which is not installed: pip install 'rtctl[{extra}]'")
