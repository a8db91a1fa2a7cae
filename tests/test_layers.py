"""The layer rule of docs/architecture.md, checked on the installed package's source.

The rule lives in one place, docs/architecture.md: the map (rooms and their layers), the
closed doors (imports a layer would allow but the rule forbids) and the computed imports
(the modules that may import by a name built at run time, and what they may reach). This
test reads those three from the document, walks every module of the package (the folders
of pyproject.toml's `package-dir`) with `ast` and fails on

* an import that points to a higher layer, or through a closed door;
* a cycle between modules (sideways imports within a layer are allowed, cycles never);
* a module that no room claims, or that two rooms claim; an entry of the rule that names no
  module (a room, a door, a computed import: the rule must not go stale);
* an `importlib.import_module` of a computed name outside the declared ones;
* a module in a folder that pyproject.toml does not install.

Every import counts: module level, function-local (lazy), under `if TYPE_CHECKING:`, and
`importlib.import_module("literal")` / `importlib.resources.files("literal")`. Each
failure names the file and line, what it imports and the rule it breaks. The second half
checks the checker on a small package built in a temporary folder, one fault at a time.
"""

from __future__ import annotations

import ast
import fnmatch
import re
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "architecture.md"

MAP_HEADING = "## The map"
DOORS_HEADER = ("modules", "may not import", "except", "because")
COMPUTED_HEADER = ("module", "may import by a computed name", "because")
# A line of the map: "<layer> <name>  <rooms>  <what they hold>" or "  <rooms>  <what they hold>".
MAP_LINE = re.compile(r"^(?:(?P<number>\d+) (?P<name>[a-z]+(?: [a-z]+)*))?\s{2,}(?P<rooms>\S+(?: \S+)*?)"
                      r"(?:\s{2,}(?P<gloss>.*))?$")
DYNAMIC_IMPORTS = {"import_module", "__import__"}   # call names whose first argument names a module
RESOURCE_ANCHORS = {"files"}                        # importlib.resources.files("package") imports it


# --- the rule, as docs/architecture.md writes it ------------------------------------------

@dataclass(frozen=True)
class Room:
    layer: int
    layer_name: str
    pattern: str      # a repository path glob; a folder ("x/") claims everything below it
    line: int         # in the document


@dataclass(frozen=True)
class Door:
    importers: tuple[str, ...]   # globs (or "layer N")
    targets: tuple[str, ...]
    exceptions: tuple[str, ...]
    because: str
    line: int


@dataclass(frozen=True)
class Computed:
    module: str
    targets: tuple[str, ...]
    line: int


@dataclass
class Rule:
    rooms: list[Room]
    doors: list[Door]
    computed: list[Computed]


def _glob(pattern: str) -> str:
    return pattern + "*" if pattern.endswith("/") else pattern


def matches(path: str, pattern: str) -> bool:
    """fnmatch on repository paths (`*` also crosses `/`); a folder pattern claims its tree."""
    return fnmatch.fnmatchcase(path, _glob(pattern))


def _ticked(cell: str) -> tuple[str, ...]:
    return tuple(re.findall(r"`([^`]+)`", cell))


def _table(lines: list[str], header: tuple[str, ...]) -> Iterator[tuple[int, list[str]]]:
    """(document line, cells) of the Markdown table whose header row is `header`."""
    for i, line in enumerate(lines):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if tuple(c.lower() for c in cells) == header:
            for j in range(i + 2, len(lines)):           # i + 1: the |---| row
                if not lines[j].lstrip().startswith("|"):
                    return
                row = [c.strip() for c in lines[j].strip().strip("|").split("|")]
                if len(row) != len(header):
                    raise ValueError(f"{DOC.name}:{j + 1}: a row of the {header[0]!r} table needs "
                                     f"{len(header)} cells")
                yield j + 1, row
            return
    raise ValueError(f"{DOC.name}: no table with the header | {' | '.join(header)} |")


def parse_rule(text: str) -> Rule:
    """The map's rooms and the two tables of the rule. ValueError names the document line."""
    lines = text.splitlines()
    try:
        start = lines.index(MAP_HEADING)
    except ValueError:
        raise ValueError(f"{DOC.name}: no {MAP_HEADING!r} heading") from None
    fence = next(i for i in range(start, len(lines)) if lines[i].startswith("```"))
    rule = Rule([], [], [])
    layer, name = 0, ""
    for i in range(fence + 2, len(lines)):                  # fence + 1: the column heads
        line = lines[i]
        if line.startswith("```"):
            break
        if not line.strip():
            continue
        m = MAP_LINE.match(line)
        if m is None or not all("/" in r for r in m["rooms"].split()):
            raise ValueError(f"{DOC.name}:{i + 1}: not a map line (rooms are paths, two spaces "
                             f"apart from the layer and from what they hold): {line!r}")
        if m["number"]:
            number = int(m["number"])
            if layer and number != layer - 1:
                raise ValueError(f"{DOC.name}:{i + 1}: layer {number} follows layer {layer}: the map "
                                 f"lists the layers from the top down, one by one to layer 1")
            layer, name = number, m["name"]
        elif not layer:
            raise ValueError(f"{DOC.name}:{i + 1}: a room before the first layer")
        rule.rooms.extend(Room(layer, name, r, i + 1) for r in m["rooms"].split())
    if layer != 1:
        raise ValueError(f"{DOC.name}: the map ends at layer {layer}, not at layer 1")
    for line_no, (importers, targets, exceptions, because) in _table(lines, DOORS_HEADER):
        rule.doors.append(Door(_ticked(importers), _ticked(targets), _ticked(exceptions), because, line_no))
    for line_no, (module, targets, _because) in _table(lines, COMPUTED_HEADER):
        (path,) = _ticked(module)
        rule.computed.append(Computed(path, _ticked(targets), line_no))
    return rule


# --- the package's modules and their imports ----------------------------------------------

@dataclass(frozen=True)
class Module:
    name: str     # dotted, as installed
    path: str     # repository path
    is_package: bool


@dataclass(frozen=True)
class Import:
    importer: str     # module name
    target: str       # module name (resolved) or the literal as written (unresolved)
    line: int
    how: str          # "import", "lazy import", "type-only import", "import_module", "computed"
    resolved: bool = True


def package_dirs(root: Path) -> tuple[dict[str, str], set[str]]:
    """pyproject's package -> folder map, and the packages it installs."""
    tool = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = set(tool["packages"])
    return dict(tool.get("package-dir", {p: p.replace(".", "/") for p in packages})), packages


def walk_modules(root: Path) -> dict[str, Module]:
    """Every .py file below the package-dir folders, by its installed dotted name."""
    dirs, _ = package_dirs(root)
    out: dict[str, Module] = {}
    for package, folder in dirs.items():
        base = root / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base)
            if any(part.startswith((".", "__pycache__")) for part in rel.parts):
                continue
            parts = [*package.split("."), *rel.with_suffix("").parts]
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            name = ".".join(parts)
            if name in out:   # a nested package-dir folder wins over its parent's subfolder
                continue
            out[name] = Module(name, path.relative_to(root).as_posix(), is_package)
    return out


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else ""
            if name == "TYPE_CHECKING":
                for child in node.body:
                    lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _function_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            lines.update(range(node.lineno, (node.end_lineno or node.lineno) + 1))
    return lines


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""


def imports_of(module: Module, root: Path, modules: dict[str, Module]) -> list[Import]:
    """Every import of the package's modules in `module`'s source, resolved to module names."""
    tree = ast.parse((root / module.path).read_text(encoding="utf-8"), module.path)
    type_only, local = _type_checking_lines(tree), _function_lines(tree)
    package = module.name if module.is_package else module.name.rpartition(".")[0]
    roots = {name.partition(".")[0] for name in modules}
    out: list[Import] = []

    def how(node: ast.AST) -> str:
        return ("type-only import" if node.lineno in type_only
                else "lazy import" if node.lineno in local else "import")

    def add(node: ast.AST, target: str, kind: str | None = None) -> None:
        if target.partition(".")[0] not in roots:   # the standard library, a dependency
            return
        out.append(Import(module.name, target, node.lineno, kind or how(node), target in modules))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(node, alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                add(node, sub if sub in modules else source)
        elif isinstance(node, ast.Call) and node.args:
            name, first = _call_name(node), node.args[0]
            literal = first.value if isinstance(first, ast.Constant) and isinstance(first.value, str) else None
            if name in DYNAMIC_IMPORTS:
                if literal is not None:
                    add(node, literal, "import_module")
                else:
                    out.append(Import(module.name, ast.unparse(first), node.lineno, "computed", False))
            elif name in RESOURCE_ANCHORS and literal is not None and literal in modules:
                add(node, literal, "import_module")
    return out


def module_literals(module: Module, root: Path, modules: dict[str, Module]) -> list[tuple[int, str]]:
    """String constants of `module` that spell a module of the package (a backend table)."""
    tree = ast.parse((root / module.path).read_text(encoding="utf-8"), module.path)
    return [(n.lineno, n.value) for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and "." in n.value
            and n.value in modules and n.value != module.name]


# --- the checks ---------------------------------------------------------------------------

@dataclass
class Checked:
    modules: dict[str, Module]
    layer_of: dict[str, Room]
    imports: list[Import]
    placement: list[str]      # modules in no room or in two; rule entries that name no module
    not_installed: list[str]
    violations: list[str]
    cycles: list[str]
    computed: list[str]


def _expand(patterns: Iterable[str], rule: Rule) -> list[str]:
    out: list[str] = []
    for p in patterns:
        m = re.fullmatch(r"layer (\d+)", p)
        out.extend(r.pattern for r in rule.rooms if r.layer == int(m[1])) if m else out.append(p)
    return out


def _in(path: str, patterns: Iterable[str]) -> bool:
    return any(matches(path, p) for p in patterns)


def _where(imp: Import, modules: dict[str, Module]) -> str:
    return f"{modules[imp.importer].path}:{imp.line}"


def place(modules: dict[str, Module], rule: Rule) -> tuple[dict[str, Room], list[str]]:
    """Each module's room, and the problems: a module in no room or in two, an entry of the
    rule (room, door, computed import) that names no module."""
    layer_of: dict[str, Room] = {}
    problems: list[str] = []
    for m in modules.values():
        rooms = [r for r in rule.rooms if matches(m.path, r.pattern)]
        if not rooms:
            problems.append(f"{m.path} ({m.name}): no room of the map in {DOC.name} claims it")
        elif len(rooms) > 1:
            problems.append(f"{m.path}: claimed by " + ", ".join(
                f"{r.pattern} (layer {r.layer}, {DOC.name}:{r.line})" for r in rooms))
        if rooms:
            layer_of[m.name] = rooms[0]
    paths = [m.path for m in modules.values()]
    entries = [(r.line, f"room {r.pattern} (layer {r.layer})", r.pattern) for r in rule.rooms]
    for door in rule.doors:
        entries += [(door.line, f"closed door: {p}", p) for p in (*door.importers, *door.targets,
                                                                   *door.exceptions) if not p.startswith("layer ")]
    for c in rule.computed:
        entries += [(c.line, f"computed import: {p}", p) for p in (c.module, *c.targets)]
    problems += [f"{DOC.name}:{line}: {what} names no module" for line, what, pattern in entries
                 if not any(matches(path, pattern) for path in paths)]
    return layer_of, problems


def gather_imports(root: Path, rule: Rule, modules: dict[str, Module]) -> tuple[list[Import], list[str]]:
    """Every import of the package, a computed one as an import of each module it may reach;
    and the problems with computed imports."""
    imports: list[Import] = []
    problems: list[str] = []
    for m in modules.values():
        found = imports_of(m, root, modules)
        imports += [i for i in found if i.how != "computed"]
        calls = [i for i in found if i.how == "computed"]
        rows = [c for c in rule.computed if c.module == m.path]
        if not rows:
            problems += [f"{_where(i, modules)}: imports a computed name ({i.target}); the rule allows "
                         f"that only in the modules of the computed-imports table of {DOC.name}" for i in calls]
            continue
        if not calls:
            problems.append(f"{DOC.name}:{rows[0].line}: {m.path} may import by a computed name but does "
                            f"not: drop the row")
        targets = [t for c in rows for t in c.targets]
        line = calls[0].line if calls else 0
        imports += [Import(m.name, o.name, line, "computed") for o in modules.values()
                    if _in(o.path, targets) and o.name != m.name]
        problems += [f"{m.path}:{lit_line}: names {literal} ({modules[literal].path}), which its "
                     f"computed-imports row ({DOC.name}:{rows[0].line}) does not cover"
                     for lit_line, literal in module_literals(m, root, modules)
                     if not _in(modules[literal].path, targets)]
    return sorted(set(imports), key=lambda i: (modules[i.importer].path, i.line, i.target, i.how)), problems


def judge(imp: Import, rule: Rule, modules: dict[str, Module], layer_of: dict[str, Room]) -> list[str]:
    """What is wrong with one import: an unknown module, an upward arrow, a closed door."""
    where = _where(imp, modules)
    if not imp.resolved:
        return [f"{where}: {imp.how} of {imp.target}: no such module in the package"]
    if imp.target == imp.importer or imp.importer not in layer_of or imp.target not in layer_of:
        return []
    out = []
    src, dst = layer_of[imp.importer], layer_of[imp.target]
    src_path, dst_path = modules[imp.importer].path, modules[imp.target].path
    if dst.layer > src.layer:
        out.append(f"{where}: {imp.how} of {imp.target} ({dst_path}): layer {src.layer} {src.layer_name} "
                   f"({src.pattern}) imports layer {dst.layer} {dst.layer_name} ({dst.pattern}); "
                   f"imports point down")
    for door in rule.doors:
        if (_in(src_path, _expand(door.importers, rule)) and not _in(src_path, door.exceptions)
                and _in(dst_path, door.targets)):
            out.append(f"{where}: {imp.how} of {imp.target} ({dst_path}): a closed door "
                       f"({DOC.name}:{door.line}): {door.because}")
    return out


def check(root: Path, rule: Rule) -> Checked:
    modules = walk_modules(root)
    _, installed = package_dirs(root)
    layer_of, placement = place(modules, rule)

    def package_of(m: Module) -> str:
        return m.name if m.is_package else m.name.rpartition(".")[0]

    not_installed = [f"{m.path}: its package {package_of(m)} is not in pyproject.toml's [tool.setuptools] "
                     f"packages (it would not be installed)" for m in modules.values()
                     if package_of(m) not in installed]
    imports, computed = gather_imports(root, rule, modules)
    violations = [v for imp in imports for v in judge(imp, rule, modules, layer_of)]
    return Checked(modules, layer_of, imports, placement, not_installed, violations,
                   find_cycles(imports, modules), computed)


def find_cycles(imports: list[Import], modules: dict[str, Module]) -> list[str]:
    """One shortest cycle per strongly connected component of the import graph, as edges."""
    edges: dict[str, dict[str, Import]] = {}
    for imp in imports:
        if imp.resolved and imp.target != imp.importer:
            edges.setdefault(imp.importer, {}).setdefault(imp.target, imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:   # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    out = []
    for comp in components:
        seen: set[tuple[str, ...]] = set()
        for start in comp:                       # the shortest cycle through each member
            path = _shortest_cycle(start, edges, set(comp))
            key = tuple(sorted(path))
            if key in seen:
                continue
            seen.add(key)
            steps = [edges[a][b] for a, b in zip(path, [*path[1:], path[0]])]
            out.append(f"cycle of {len(path)} modules (a tangle of {len(comp)}): " + "; ".join(
                f"{_where(s, modules)} {s.how} of {s.target}" for s in steps))
    return out


def _shortest_cycle(start: str, edges: dict[str, dict[str, Import]], members: set[str]) -> list[str]:
    """Breadth first from `start` back to it, inside one strongly connected component."""
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(edges.get(v, {})):
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return path[::-1]
                if w not in previous:
                    previous[w] = v
                    following.append(w)
        frontier = following
    raise AssertionError(f"{start} is in a component but on no cycle")


def _report(title: str, problems: list[str]) -> None:
    """Fail with one line per problem (the checker's own state stays out of the message)."""
    if problems:
        pytest.fail(f"{title} ({len(problems)}):\n  " + "\n  ".join(problems), pytrace=False)


# --- the repository -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def checked() -> Checked:
    return check(ROOT, parse_rule(DOC.read_text(encoding="utf-8")))


def test_every_module_is_in_one_room_and_every_rule_entry_names_a_module(checked):
    _report("modules the map does not place in exactly one room, entries of the rule with no module",
            checked.placement)


def test_every_module_is_installed(checked):
    _report("modules the wheel would leave out", checked.not_installed)


def test_imports_point_down_and_through_no_closed_door(checked):
    _report("imports against the layer rule", checked.violations)


def test_no_import_cycle(checked):
    _report("import cycles", checked.cycles)


def test_computed_imports_are_the_declared_ones(checked):
    _report("computed imports outside the rule", checked.computed)


SCREEN_LINES, SCREEN_COLUMNS = 45, 100   # the "fits on one screen" of a terminal or a page


def test_the_map_fits_one_screen():
    lines = DOC.read_text(encoding="utf-8").splitlines()
    start = lines.index(MAP_HEADING)
    fence = next(i for i in range(start, len(lines)) if lines[i].startswith("```"))
    end = next(i for i in range(fence + 1, len(lines)) if lines[i].startswith("```"))
    block = lines[fence + 1:end]
    assert len(block) <= SCREEN_LINES and max(map(len, block)) <= SCREEN_COLUMNS, (
        f"the map is {len(block)} lines of up to {max(map(len, block))} characters")


def test_the_check_sees_the_package():
    """The walk finds the installed packages' modules and their imports (not a vacuous pass)."""
    modules = walk_modules(ROOT)
    assert {"rtctl.cli", "rtctl.drivers.base", "rtctl.hil.plant", "rtctl.controllers"} <= set(modules)
    assert modules["rtctl.drivers.base"].path == "drivers/base.py"
    imports = [i for m in modules.values() for i in imports_of(m, ROOT, modules)]
    assert len(imports) > 100
    assert any(i.how == "lazy import" for i in imports)


# --- the checker on a package made for it -------------------------------------------------

FIXTURE_DOC = """\
# a package

## The map

```text
layer       rooms                      what they hold
3 top       pkg/cli.py pkg/cmds/       entry points
2 middle    pkg/mid.py pkg/reg.py      computation
1 bottom    pkg/__init__.py pkg/low.py pkg/sim/  facts; the simulator
```

| modules | may not import | except | because |
|---|---|---|---|
| `layer 2` | `pkg/sim/` | | the middle never imports the simulator |

| module | may import by a computed name | because |
|---|---|---|
| `pkg/reg.py` | `pkg/mid.py` | its backends |
"""

CLEAN = {
    "pkg/__init__.py": '"""pkg."""\n',
    "pkg/low.py": "import math\n",
    "pkg/sim/__init__.py": "",
    "pkg/sim/plant.py": "from pkg import low\n",
    "pkg/mid.py": "from pkg.low import x\n",
    "pkg/reg.py": "import importlib\nB = {'a': 'pkg.mid'}\n\ndef get(n):\n    return importlib.import_module(B[n])\n",
    "pkg/cli.py": "from pkg import mid, low\nimport pkg.sim.plant\n",
    "pkg/cmds/__init__.py": "",
    "pkg/cmds/run.py": "from ..mid import y\n",
}


def make_package(tmp: Path, files: dict[str, str]) -> Rule:
    (tmp / "pyproject.toml").write_text('[tool.setuptools]\npackages = ["pkg", "pkg.sim", "pkg.cmds"]\n'
                                        '[tool.setuptools.package-dir]\n"pkg" = "pkg"\n')
    for rel, text in files.items():
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp / rel).write_text(text)
    return parse_rule(FIXTURE_DOC)


@pytest.fixture()
def checker(tmp_path):
    """check() on CLEAN with some files replaced or added: {repository path: source}."""
    def run(changes: dict[str, str] | None = None) -> Checked:
        return check(tmp_path, make_package(tmp_path, {**CLEAN, **(changes or {})}))
    return run


def test_checker_passes_the_clean_package(checker):
    c = checker()
    assert not (c.placement or c.not_installed or c.violations or c.cycles or c.computed), c
    assert c.layer_of["pkg.cli"].layer == 3 and c.layer_of["pkg.sim.plant"].layer == 1
    # the computed import reaches its declared backend; the relative import resolves
    assert any(i.importer == "pkg.reg" and i.target == "pkg.mid" and i.how == "computed" for i in c.imports)
    assert any(i.importer == "pkg.cmds.run" and i.target == "pkg.mid" for i in c.imports)


def test_checker_reports_an_upward_lazy_import_with_file_and_line(checker):
    c = checker({"pkg/low.py": "import math\n\ndef f():\n    from pkg import mid\n"})
    assert c.violations == [
        "pkg/low.py:4: lazy import of pkg.mid (pkg/mid.py): layer 1 bottom (pkg/low.py) imports layer 2 "
        "middle (pkg/mid.py); imports point down"]


def test_checker_reports_type_only_and_literal_import_module(checker):
    c = checker({"pkg/low.py": "import importlib\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    import pkg.cli\nM = importlib.import_module('pkg.mid')\n"})
    assert [v.split(":")[1] + " " + v.split(": ")[1].split(" (")[0] for v in c.violations] == [
        "4 type-only import of pkg.cli", "5 import_module of pkg.mid"]


def test_checker_reports_a_closed_door(checker):
    c = checker({"pkg/mid.py": "from pkg.sim import plant\n"})
    assert len(c.violations) == 1 and "closed door" in c.violations[0]
    assert "the middle never imports the simulator" in c.violations[0]


def test_checker_reports_a_cycle_with_each_edge(checker):
    c = checker({"pkg/mid.py": "from pkg.reg import get\n"})   # reg -> mid by its computed import
    assert len(c.cycles) == 1
    assert c.cycles[0].startswith("cycle of 2 modules") and "pkg/mid.py:1 import of pkg.reg" in c.cycles[0]
    assert "pkg/reg.py:5 computed of pkg.mid" in c.cycles[0]


def test_checker_reports_unclaimed_unknown_and_uninstalled_modules(checker):
    c = checker({"pkg/extra.py": "import pkg.gone\n", "pkg/sub/x.py": ""})
    assert any(u.startswith("pkg/extra.py (pkg.extra): no room") for u in c.placement)
    assert any("pkg.gone: no such module" in v for v in c.violations)
    assert any(n.startswith("pkg/sub/x.py") for n in c.not_installed)


def test_checker_reports_undeclared_computed_imports(checker):
    c = checker({"pkg/mid.py": "import importlib\n\ndef f(n):\n    return importlib.import_module(n)\n",
                 "pkg/reg.py": "import importlib\nB = {'a': 'pkg.mid', 'b': 'pkg.sim.plant'}\n"
                               "def get(n):\n    return importlib.import_module(B[n])\n"})
    assert any(p.startswith("pkg/mid.py:4: imports a computed name (n)") for p in c.computed)
    assert any(p.startswith("pkg/reg.py:2: names pkg.sim.plant") for p in c.computed)


def test_checker_reports_a_rule_entry_that_names_no_module(tmp_path):
    rule = make_package(tmp_path, CLEAN)
    rule.doors[0] = Door(("layer 2",), ("pkg/simulator/",), (), "renamed", 99)
    c = check(tmp_path, rule)
    assert c.placement == [f"{DOC.name}:99: closed door: pkg/simulator/ names no module"]


def test_checker_rejects_a_malformed_map():
    with pytest.raises(ValueError, match="not a map line"):
        parse_rule(FIXTURE_DOC.replace("pkg/mid.py pkg/reg.py      computation",
                                       "pkg/mid.py pkg/reg.py computation"))
