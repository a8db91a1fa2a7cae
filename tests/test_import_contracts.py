"""The layer rule as configuration: the import contracts of pyproject.toml, run by lint-imports.

`drivers/`, `hil/` and `configs/` install inside the package (`rtctl.drivers`, ...), so the
source tree is laid out as it installs in a temporary folder and lint-imports reads it
there. Each contract is shown to fail on a deliberately wrong import of its kind (a lazy
upward import, a type-only one, a closed door), so a contract that checks nothing cannot
pass. What a static rule cannot see, the modules a run really loads, is checked by running
it: tests/test_run_imports.py.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGE_DIRS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
CONTRACTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
LINT = Path(sys.executable).with_name("lint-imports")
# The only modules that import by a computed name, and the package each may reach that way.
COMPUTED_IMPORTS = {"rtctl.cli": "rtctl.commands.", "rtctl.drivers.registry": "rtctl.drivers.backends.",
                    "rtctl.core.extras": "(third-party only)"}   # probes the extras' packages, no rtctl module


def stage(dest: Path) -> Path:
    """Copy the package's folders to `dest` laid out as they install; returns `dest`."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for package, folder in sorted(PACKAGE_DIRS.items(), key=lambda kv: kv[0].count(".")):
        shutil.copytree(ROOT / folder, dest / package.replace(".", "/"), ignore=ignore,
                        dirs_exist_ok=True)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def lint(tree: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LINT), "--no-cache", "--config", str(tree / "pyproject.toml")],
                          cwd=tree, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def clean_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return stage(tmp_path_factory.mktemp("staged"))


def modules_of(tree: Path) -> list[str]:
    return sorted(".".join(p.relative_to(tree).with_suffix("").parts).removesuffix(".__init__")
                  for p in (tree / "rtctl").rglob("*.py"))


def test_the_package_keeps_every_contract(clean_tree: Path) -> None:
    proc = lint(clean_tree)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken" in proc.stdout
    # Not a vacuous pass: the tree the linter read holds the whole package, hil and drivers too.
    analysed = int(proc.stdout.split("Analyzed ")[1].split(" files")[0])
    assert analysed == len(modules_of(clean_tree)) and analysed > 80


def test_every_module_lies_in_a_layer(clean_tree: Path) -> None:
    """A new module outside every layer would escape the rule: each module is in one layer."""
    layers = next(c for c in CONTRACTS if c["type"] == "layers")["layers"]
    roots = [m.strip() for layer in layers for m in layer.replace("|", ":").split(":")]
    unplaced = [m for m in modules_of(clean_tree) if m not in ("rtctl", "rtctl.drivers", "rtctl.hil",
                                                               "rtctl.configs", "rtctl.configs.scenarios")
                and not any(m == r or m.startswith(r + ".") for r in roots)]
    assert unplaced == []


def test_computed_imports_are_the_declared_ones(clean_tree: Path) -> None:
    """importlib.import_module is invisible to a static rule: only the CLI's subcommand table
    and the driver registry use it, and the registry's table names only backends."""
    found = {}
    for module in modules_of(clean_tree):
        path = clean_tree / (module.replace(".", "/") + ".py")
        if not path.exists():
            path = path.with_suffix("") / "__init__.py"
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.Attribute) and n.attr == "import_module" for n in ast.walk(tree)):
            found[module] = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
                             and isinstance(n.value, str) and n.value.startswith("rtctl.")]
    assert set(found) == set(COMPUTED_IMPORTS)
    for module, reach in COMPUTED_IMPORTS.items():
        assert all(name.startswith(reach) for name in found[module]), (module, found[module])
    assert len(found["rtctl.drivers.registry"]) == 3


WRONG_IMPORTS = {
    "an upward import inside a function": (
        "rtctl/core/units.py", "\n\ndef _late():\n    from rtctl.runtime import loop\n    return loop\n",
        "the layers"),
    "an upward import under TYPE_CHECKING": (
        "rtctl/controllers/base.py",
        "\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from rtctl.daemon.service import Daemon\n",
        "the layers"),
    "the runtime importing the simulated world": (
        "rtctl/runtime/safety.py", "\nimport rtctl.hil.plant.hydraulics\n",
        "what runs on the rig"),
    "a serial driver importing the plant": (
        "rtctl/drivers/backends/serial_driver.py", "\nfrom rtctl.hil.plant import encoder\n",
        "what runs on the rig"),
    "the DSP's firmware reading the user's config": (
        "rtctl/hil/dsp/runner.py", "\nfrom rtctl.config import Config\n",
        "the virtual DSP's firmware"),
}


@pytest.mark.parametrize("case", sorted(WRONG_IMPORTS))
def test_a_wrong_import_breaks_its_contract(case: str, tmp_path: Path) -> None:
    relpath, addition, contract = WRONG_IMPORTS[case]
    tree = stage(tmp_path)
    target = tree / relpath
    target.write_text(target.read_text() + addition)
    proc = lint(tree)
    assert proc.returncode != 0, proc.stdout[-2000:]
    broken = [line for line in proc.stdout.splitlines() if " BROKEN" in line]
    assert len(broken) == 1 and broken[0].startswith(contract), proc.stdout[-2000:]
