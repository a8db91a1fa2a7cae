"""The wheel as a lab installs it: built from a copy of the sources, installed into a fresh
virtual environment, run from a directory outside the clone.

To stay fast (no download, no compile), the new environment gets the wheel only
(`pip install --no-deps`) and sees the dependencies through a .pth file naming this
environment's site-packages; the project itself is importable from the new environment only
(asserted: `rtctl.__file__` lies inside it; a .pth line adds a directory to sys.path but
does not run the .pth files in it, so an editable install here is not picked up).
Deselect with `-m "not wheel"`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from conftest import ROOT, SHIPPED_SCENARIOS

pytestmark = pytest.mark.wheel

SOURCES = ("rtctl", "drivers", "hil", "configs", "pyproject.toml", "README.md", "LICENSE")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                           "--disable-pip-version-check", "-w", str(out), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    (whl,) = out.glob("rtctl-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=120)
    py = env_dir / "bin" / "python"
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--quiet",
                           "--disable-pip-version-check", str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(site, "_rtctl_test_dependencies.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    return env_dir


@pytest.fixture()
def run(venv, tmp_path):
    """Run a command of the new environment in an empty directory outside the clone."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RTCTL_DEBUG", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"

    def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
        return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=env)
    return _run


def test_wheel_holds_the_data_and_no_generic_top_level_package(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"rtctl", f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.dist-info"}, tops
    for data in ("configs/testbed.yaml", "configs/serial-dsp.yaml", "configs/can-dsp.yaml", "configs/rtctl.dbc",
                 "configs/rtctl.service", "configs/scenarios/step.yaml", "configs/scenarios/tracking.yaml",
                 "configs/scenarios/disturbance-step.yaml", "drivers/wire/can_codec.py", "hil/dsp/cli.py"):
        assert f"rtctl/{data}" in names, data
    shipped = sorted(p.name for p in (ROOT / "configs" / "scenarios").glob("*.yaml"))
    assert sorted(n.rsplit("/", 1)[1] for n in names if n.startswith("rtctl/configs/scenarios/")) == shipped


def test_the_installed_package_is_the_one_imported(run, venv, tmp_path):
    proc = run(str(venv / "bin" / "python"), "-c",
               "import rtctl, rtctl.drivers, rtctl.hil, importlib.util as u; print(rtctl.__file__); "
               "print(u.find_spec('drivers'), u.find_spec('hil'), u.find_spec('configs'))")
    assert proc.returncode == 0, proc.stderr
    where, generic = proc.stdout.splitlines()
    assert Path(where).resolve().is_relative_to(venv.resolve()), where
    assert generic == "None None None"


def test_hil_from_any_directory(run, tmp_path):
    proc = run("rtctl", "hil", "--controller", "pid", "--scenario", "step", "--json", "--log", "run.csv")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["scenario"] == "step" and out["cycles"] == 3000 and out["fault"] is None
    text = (tmp_path / "run.csv").read_text()
    assert "# config: " in text and "rtctl/configs/testbed.yaml" in text


def test_compare_check_config_and_list(run):
    proc = run("rtctl", "compare", "--scenario", "disturbance-step", "--rate-hz", "500", "--json")
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) == {"pid", "smc-sob", "smc-sdob"}
    proc = run("rtctl", "check-config", "can-dsp.yaml", "--scenario", "tracking")
    assert proc.returncode == 0 and "driver: can" in proc.stdout and "scenario tracking: ok" in proc.stdout, \
        proc.stderr
    proc = run("rtctl", "list", "scenarios")
    assert proc.returncode == 0, proc.stderr
    assert [line.split()[0] for line in proc.stdout.splitlines()] == SHIPPED_SCENARIOS
    proc = run("rtctl", "dbc")
    assert proc.returncode == 0 and "BO_ 34 FEEDBACK: 8 DSP" in proc.stdout, proc.stderr


def test_virtual_dsp_from_any_directory(run, venv):
    proc = run(str(venv / "bin" / "python"), "-m", "rtctl.hil.dsp", "--config", "serial-dsp.yaml",
               "--transport", "serial", "--port", "pty", "--duration-s", "0.5", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "event=ready" in proc.stdout + proc.stderr


def test_a_users_file_wins_over_a_shipped_name(run, tmp_path):
    (tmp_path / "step.yaml").write_text("name: mine\nduration_s: 1\ninitial_position_mm: 10\n"
                                        "reference: {type: hold, position_mm: 10}\n"
                                        "evaluation: {kind: tracking}\n")
    proc = run("rtctl", "hil", "--scenario", "step.yaml", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["scenario"] == "mine" and out["cycles"] == 1000


@pytest.fixture(scope="module")
def bare_venv(wheel, tmp_path_factory) -> Path:
    """A second fresh environment with the wheel and no extras: the dependencies seen through
    the .pth as above, less the extras' packages (tests/support/no_extras.py, imported first
    by a .pth line, makes them fail to import as if not installed)."""
    env_dir = tmp_path_factory.mktemp("bare") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=120)
    py = env_dir / "bin" / "python"
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--quiet",
                           "--disable-pip-version-check", str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    shutil.copy2(ROOT / "tests" / "support" / "no_extras.py", site / "no_extras.py")
    (site / "_rtctl_test_dependencies.pth").write_text("".join(f"{d}\n" for d in sorted(deps)) + "import no_extras\n")
    return env_dir


def test_a_fresh_install_without_extras_runs_the_loop_against_the_virtual_dsp(bare_venv, tmp_path):
    """The issue's "Done when": `pip install <wheel>` (no extras), then `rtctl run` against `rtctl dsp`."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RTCTL_DEBUG", "VIRTUAL_ENV")}
    env["PATH"] = f"{bare_venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    dsp = subprocess.Popen(["rtctl", "dsp", "--config", "serial-dsp.yaml", "--transport", "serial", "--port", "pty",
                            "--sched-fifo", "49", "--duration-s", "60"], cwd=tmp_path, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = dsp.stdout.readline()
        assert "event=ready" in ready, ready + dsp.stderr.read()
        port = dict(kv.split("=", 1) for kv in ready.split()[1:])["port"]
        (tmp_path / "rig.yaml").write_text("extends: serial-dsp.yaml\ndaemon: {sched_fifo_priority: 50}\n"
                                           "envelope: {host_stall_ms: 1000}\n")
        proc = subprocess.run(["rtctl", "run", "--config", "rig.yaml", "--port", port, "--duration-s", "1",
                               "--socket", str(tmp_path / "s")], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=120)
        # exit 4 only for an overrun burst a shared host may cause (conftest.assert_daemon_ran)
        assert proc.returncode == 0 or (proc.returncode == 4 and "overrun burst" in proc.stderr), proc.stderr
        assert "running: pid at 1000 Hz on serial" in proc.stderr, proc.stderr
        dbc = subprocess.run(["rtctl", "dbc"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
        assert dbc.returncode == 2 and "pip install 'rtctl[dbc]'" in dbc.stderr, dbc.stderr
    finally:
        dsp.kill()
        dsp.wait()
