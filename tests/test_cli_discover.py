"""A CLI a new user can find their way in: listings, descriptions and defaults, -v/-q,
shell completion, shipped names from any directory, plotting as an optional extra."""

from __future__ import annotations

import argparse
import shutil
import subprocess

import pytest

from conftest import CONFIGS, SHIPPED_SCENARIOS, assert_daemon_ran, run_cli
from rtctl.cli import build_parser
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.hil.plant.faults import FAULT_NAMES
from rtctl.drivers.registry import DRIVER_NAMES


def _one_line_exit_2(proc, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: "), proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("kind,names", [
    ("scenarios", sorted(p.stem for p in (CONFIGS / "scenarios").glob("*.yaml"))),
    ("controllers", list(CONTROLLER_NAMES)),
    ("faults", list(FAULT_NAMES)),
    ("drivers", list(DRIVER_NAMES)),
    ("configs", sorted(p.name for p in CONFIGS.glob("*.yaml"))),
])
def test_list_names_each_kind(kind, names, tmp_path):
    proc = run_cli("list", kind, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = proc.stdout.splitlines()
    assert [r.split()[0] for r in rows] == names
    assert all(len(r.split()) > 1 for r in rows)   # each with a description


def test_list_without_a_kind_lists_all_under_headings():
    proc = run_cli("list")
    assert proc.returncode == 0, proc.stderr
    for heading in ("scenarios:", "controllers:", "faults:", "drivers:", "configs:"):
        assert heading in proc.stdout.splitlines()


def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield name, child
                yield from _subparsers(child)


def test_every_subcommand_has_a_description_and_shows_its_defaults():
    parser = build_parser()
    top = dict((n, p) for n, p in _subparsers(parser) if p.prog.count(" ") == 1)
    assert {"hil", "compare", "run", "ctl", "check-config", "list", "dbc", "completion"} <= set(top)
    for name, sub in top.items():
        assert sub.description, name
        text = " ".join(sub.format_help().split())
        for action in sub._actions:
            if action.help in (None, argparse.SUPPRESS) or action.default in (None, False, argparse.SUPPRESS, []):
                continue
            assert "default" in " ".join((action.help or "").split()) or f"(default: {action.default})" in text, \
                (name, action.dest)


def test_quiet_and_verbose(tmp_path):
    loud = run_cli("run", "--duration-s", "0.3", "--socket", str(tmp_path / "a"), timeout=60)
    quiet = run_cli("-q", "run", "--duration-s", "0.3", "--socket", str(tmp_path / "b"), timeout=60)
    quiet_after = run_cli("run", "-q", "--duration-s", "0.3", "--socket", str(tmp_path / "c"), timeout=60)
    verbose = run_cli("run", "-v", "--duration-s", "0.3", "--socket", str(tmp_path / "d"), timeout=60)
    for proc in (loud, quiet, quiet_after, verbose):
        assert_daemon_ran(proc)   # the log levels are judged here, not the loop's timing
    assert " INFO " in loud.stderr and " DEBUG " not in loud.stderr
    assert " INFO " not in quiet.stderr and " INFO " not in quiet_after.stderr
    assert " INFO " in verbose.stderr
    assert run_cli("-v", "-q", "list").returncode == 2


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_completion_scripts(shell, tmp_path):
    proc = run_cli("completion", shell)
    assert proc.returncode == 0, proc.stderr
    for word in ("hil", "compare", "check-config", "--scenario", "--controller"):
        assert word in proc.stdout, word
    exe = shutil.which(shell)
    if exe is not None:   # the script parses in the shell it is for
        script = tmp_path / f"rtctl.{shell}"
        script.write_text(proc.stdout)
        check = subprocess.run([exe, "-n", str(script)], capture_output=True, text=True, timeout=30)
        assert check.returncode == 0, check.stderr


def test_shipped_names_resolve_from_any_directory_and_a_users_file_wins(tmp_path):
    proc = run_cli("check-config", "can-dsp.yaml", "--scenario", "tracking", cwd=tmp_path)
    assert proc.returncode == 0 and "driver: can" in proc.stdout, proc.stderr
    (tmp_path / "can-dsp.yaml").write_text(f"extends: {CONFIGS / 'testbed.yaml'}\nloop: {{rate_hz: 500}}\n")
    proc = run_cli("check-config", "can-dsp.yaml", cwd=tmp_path)
    assert proc.returncode == 0 and "500 Hz" in proc.stdout and "driver: loopback" in proc.stdout, proc.stderr
    proc = run_cli("hil", "--scenario", "nosuch", cwd=tmp_path)
    _one_line_exit_2(proc, "unknown scenario", ", ".join(SHIPPED_SCENARIOS))
    proc = run_cli("check-config", "nosuch.yaml", cwd=tmp_path)
    _one_line_exit_2(proc, "nosuch.yaml", "file not found")


@pytest.fixture()
def no_matplotlib(tmp_path, monkeypatch):
    """A matplotlib that cannot be imported, as on a controller box without the [plot] extra."""
    fake = tmp_path / "shadow" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named matplotlib')\n")
    monkeypatch.setenv("PYTHONPATH", str(fake.parent))


def test_plot_without_matplotlib_is_one_line_before_the_run(no_matplotlib, tmp_path):
    proc = run_cli("hil", "--realtime", "--duration-s", "30", "--plot", str(tmp_path / "x.png"), timeout=30)
    _one_line_exit_2(proc, "--plot", "pip install 'rtctl[plot]'")
    assert proc.stdout == ""
    proc = run_cli("compare", "--out", str(tmp_path / "figs"), timeout=30)
    _one_line_exit_2(proc, "--out", "rtctl[plot]")
    assert proc.stdout == ""


def test_runs_without_matplotlib_when_no_plot_is_asked(no_matplotlib, tmp_path):
    proc = run_cli("hil", "--duration-s", "0.5", "--json", "--log", str(tmp_path / "x.csv"))
    assert proc.returncode == 0, proc.stderr
    assert run_cli("compare", "--scenario", "disturbance-step", "--rate-hz", "500").returncode == 0
