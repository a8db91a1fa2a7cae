"""Imported first (a .pth line, or `python -c "import no_extras; ..."`): the optional
packages of rtctl's extras become impossible to import, as on a controller box that
installed rtctl with no extras (ModuleNotFoundError)."""

from __future__ import annotations

import importlib.abc
import sys

BLOCKED = ("scipy", "threadpoolctl", "cantools", "matplotlib", "distributed", "shtab")


class _NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (no extras installed)", name=name)
        return None


for _name in list(sys.modules):
    if _name.split(".")[0] in BLOCKED:
        del sys.modules[_name]
sys.meta_path.insert(0, _NotInstalled())
