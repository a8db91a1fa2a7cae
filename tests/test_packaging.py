"""Packaging: the controller box's install (no extras) runs the loop, and every tool that
needs an extra says which in one line (exit 2) before any work; the extras and the licence
are in the metadata. "No extras" is emulated by tests/support/no_extras.py, imported first
in each process: the optional packages then fail to import as if not installed."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib

import pytest

from conftest import CONFIGS, ROOT
from support.dsp import DspProcess

CORE = {"numpy", "pyyaml", "python-can", "pyserial", "numba"}
PRELUDE = "import sys, no_extras; from rtctl.cli import main; sys.argv[0] = 'rtctl'; sys.exit(main())"


def bare(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`rtctl ARGS` in a process without the extras' packages."""
    env = dict(os.environ, PYTHONPATH=str(ROOT / "tests" / "support"))
    env.pop("RTCTL_DEBUG", None)
    return subprocess.run([sys.executable, "-c", PRELUDE, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=env)


def _name(req: str) -> str:
    return req.split(">")[0].split("=")[0].split("[")[0].strip().lower()


def test_the_metadata_the_controller_box_installs_only_what_the_loop_needs():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert {_name(r) for r in meta["dependencies"]} == CORE
    extras = meta["optional-dependencies"]
    assert {"study", "dbc", "plot", "dask", "completion"} <= set(extras)
    assert "distributed" not in {_name(r) for r in extras["test"]}
    assert meta["license"] == {"file": "LICENSE"} and (ROOT / "LICENSE").read_text().startswith("MIT License")


def test_the_loop_runs_against_the_virtual_dsp_without_any_extra(tmp_path):
    """`rtctl dsp` and `rtctl run` over a pty, both without the extras (the issue's "Done when")."""
    rig = tmp_path / "rig.yaml"
    rig.write_text("extends: serial-dsp.yaml\ndaemon: {sched_fifo_priority: 50}\nenvelope: {host_stall_ms: 1000}\n")

    class BareDsp(DspProcess):
        COMMAND = ("-c", "import sys, no_extras, runpy; sys.argv[0] = 'dsp'; "
                         "runpy.run_module('rtctl.hil.dsp', run_name='__main__')")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(ROOT / "tests" / "support")
    try:
        dsp = BareDsp("--config", str(CONFIGS / "serial-dsp.yaml"), "--transport", "serial", "--port", "pty")
    finally:
        os.environ.pop("PYTHONPATH") if old is None else os.environ.__setitem__("PYTHONPATH", old)
    with dsp:
        proc = bare("run", "--config", str(rig), "--port", dsp.port, "--duration-s", "1",
                    "--socket", str(tmp_path / "s"))
    # exit 4 only for an overrun burst a shared host may cause (conftest.assert_daemon_ran)
        assert proc.returncode == 0 or (proc.returncode == 4 and "overrun burst" in proc.stderr), proc.stderr
        assert "running: pid at 1000 Hz on serial" in proc.stderr, proc.stderr
    assert "No module named" not in proc.stderr


@pytest.mark.parametrize("argv, extra", [
    (["identify", "run.csv"], "study"),
    (["identify-study", "--samples", "1"], "study"),
    (["robustness", "--samples", "2"], "study"),
    (["tune", "--quick"], "study"),
    (["tune-robust", "--samples", "2"], "study"),
    (["dbc"], "dbc"),
    (["completion", "bash"], "completion"),
    (["hil", "--plot", "{tmp}/run.png"], "plot"),
    (["compare", "--out", "{tmp}/out"], "plot"),
])
def test_a_tool_that_needs_an_extra_names_it_in_one_line(tmp_path, argv, extra):
    proc = bare(*[a.format(tmp=tmp_path) for a in argv], timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert f"pip install 'rtctl[{extra}]'" in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "run.png").exists()


@pytest.mark.parametrize("argv", [["check-config", "can-dsp.yaml"], ["list"], ["init", "{tmp}/rig.yaml"],
                                  ["hil", "--duration-s", "0.5"]])
def test_the_controller_box_tools_need_no_extra(tmp_path, argv):
    proc = bare(*[a.format(tmp=tmp_path) for a in argv], timeout=120)
    assert proc.returncode == 0, proc.stderr
