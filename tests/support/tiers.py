"""The suite's tiers: which tests start processes, which run in real time, which are slow.

    in-process (unmarked)  a test of code in this interpreter, on simulated time: the fast tier
    process                starts another process (the CLI as a user runs it, the virtual DSP,
                           a daemon, a worker pool, a Dask cluster, a pseudo-terminal peer)
    realtime               runs a loop or a device on the wall clock and judges its timing
    slow                   longer than SLOW_S on a quiet machine (marked by hand)
    wheel                  builds the wheel and installs it (marked by hand)

A test's own marks are kept. Otherwise `process` and `realtime` are inferred from its source
and the source of the module-level fixtures and helpers it names (`classify`). In the fast
tier the inference is checked at run time: a test that starts a process fails, naming the
mark it needs (`guard_processes`), so a missed case shows at once instead of slowing the
inner loop.
"""

from __future__ import annotations

import ast
import functools
import re
import subprocess
from pathlib import Path

import pytest

SLOW_S = 10.0
TIERS = ("process", "realtime", "slow", "wheel")
FAST_EXPRESSION = "not (" + " or ".join(TIERS) + ")"

_PROCESS = re.compile(r"\b(subprocess|Popen|run_cli|DspProcess|wait_up|wait_daemon_running|ProcessPool"
                      r"|process_pool|multiprocessing|LocalCluster|dask_campaign|openpty|os\.fork)\b"
                      r"|workers=[2-9]")
_REALTIME = re.compile(r"\b(MonotonicClock|loop_thread|sched_fifo|SCHED_FIFO|SlackGate|time\.sleep"
                       r"|threading\.Thread)\b|realtime=True|--realtime")


@functools.cache
def _module_index(path: str) -> tuple[str, dict[str, ast.AST]]:
    src = Path(path).read_text()
    tree = ast.parse(src)
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    return src, defs


def _closure_source(path: str, name: str) -> str:
    """The source of `name` and of every module-level function or class it names, transitively."""
    src, defs = _module_index(path)
    seen: set[str] = set()
    todo = [name]
    parts: list[str] = []
    while todo:
        n = todo.pop()
        if n in seen or n not in defs:
            continue
        seen.add(n)
        node = defs[n]
        parts.append(ast.get_source_segment(src, node) or "")
        todo.extend(x.id for x in ast.walk(node) if isinstance(x, ast.Name))
        if isinstance(node, ast.FunctionDef):
            todo.extend(a.arg for a in node.args.args)    # fixtures requested by name
    return "\n".join(parts)


def classify(path: str, function: str) -> set[str]:
    """The inferred tiers of test `function` in the file `path` (empty: in-process)."""
    text = _closure_source(path, function)
    tiers = set()
    if _PROCESS.search(text):
        tiers.add("process")
    if _REALTIME.search(text):
        tiers.add("realtime")
    return tiers


def mark_items(items: list[pytest.Item]) -> None:
    """Add the inferred marks to each collected test that has none of the tiers' own."""
    for item in items:
        if any(item.get_closest_marker(t) for t in TIERS):
            continue
        func = getattr(item, "function", None)
        if func is None:
            continue
        for tier in sorted(classify(str(item.path), func.__name__)):
            item.add_marker(getattr(pytest.mark, tier))


def refuse_processes(monkeypatch: pytest.MonkeyPatch, nodeid: str) -> None:
    """Make starting a process fail the test `nodeid`: in the fast tier it belongs in `process`."""

    def refuse(self: subprocess.Popen, *args: object, **kwargs: object) -> None:
        pytest.fail(f"{nodeid} starts a process: mark it @pytest.mark.process (tests/support/tiers.py)",
                    pytrace=False)

    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
