"""configs/serial-dsp.yaml, can-dsp.yaml and can-sim.yaml: testbed.yaml plus a working driver
section; the README's recipes (the virtual DSP and the daemon as two processes) run as given."""

from __future__ import annotations

import pytest

from rtctl.drivers.wire import protocol
from rtctl.drivers.registry import make_driver
from rtctl.config import load_config
from tests.conftest import CONFIGS
from support.dsp import DspProcess


@pytest.mark.parametrize("name, driver", [("serial-dsp.yaml", "serial"), ("can-dsp.yaml", "can"),
                                          ("can-sim.yaml", "can")])
def test_config_extends_testbed_with_a_driver_section(name, driver):
    cfg = load_config(CONFIGS / name)
    base = load_config(CONFIGS / "testbed.yaml")
    assert cfg.driver.name == driver
    mine = {k: v for k, v in cfg.raw.items() if k != "driver"}
    theirs = {k: v for k, v in base.raw.items() if k != "driver"}
    assert mine == theirs, f"{name} must take every section but driver: from testbed.yaml"
    make_driver(cfg.driver.name, **cfg.driver.options)        # every key is a known option


def test_serial_config_drives_the_virtual_dsp():
    cfg = load_config(CONFIGS / "serial-dsp.yaml")
    with DspProcess("--config", str(CONFIGS / "serial-dsp.yaml"), "--transport", "serial",
                    "--port", "pty") as dsp:
        options = dict(cfg.driver.options, port=dsp.port)
        with make_driver(cfg.driver.name, **options) as d:
            assert d.version[0] == protocol.PROTOCOL_VERSION
            assert d.status().extra["resolution_m"] == pytest.approx(cfg.encoder.resolution_m)


def _recipe_config(tmp_path, shipped: str):
    """The shipped config as a rig would copy it: `extends:` by the shipped name, plus the
    daemon settings of the tests' daemons (conftest.daemon_config: SCHED_FIFO, a 1 s host
    stall in the envelope, so a shared machine's stalls do not fault a test about the wire)."""
    path = tmp_path / "rig.yaml"
    path.write_text(f"extends: {shipped}\ndaemon: {{sched_fifo_priority: 50}}\nenvelope: {{host_stall_ms: 1000}}\n")
    return path


@pytest.mark.parametrize("shipped, dsp_args", [
    ("serial-dsp.yaml", ("--transport", "serial", "--port", "pty")),
    ("can-sim.yaml", ("--transport", "can")),
])
def test_the_readme_recipe_runs_between_two_processes_from_mid_stroke(tmp_path, shipped, dsp_args):
    """`rtctl dsp --config X ...` then `rtctl run --config X`: the daemon runs, the DSP starts
    mid-stroke (no end_stop fault, the issue's first run), and the CAN config's udp_multicast
    bus carries the frames between the two processes (python-can's `virtual` bus does not)."""
    import subprocess
    import sys

    from conftest import ROOT
    from support.daemon import ctl, wait_up

    cfg = load_config(CONFIGS / shipped)
    sock = tmp_path / "c.sock"
    with DspProcess("--config", str(CONFIGS / shipped), *dsp_args) as dsp:
        port = ["--port", dsp.port] if cfg.driver.name == "serial" else []
        proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(_recipe_config(tmp_path, shipped)),
                                 *port, "--socket", str(sock), "--duration-s", "30"],
                                cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        try:
            st = wait_up(sock, proc)
            assert st["device_faults"] == [] and st["fault"] is None, st
            assert st["position_mm"] == pytest.approx(cfg.plant.stroke_m / 2 * 1e3, abs=0.5)
            assert st["driver"]["frames_rx"] > 0
            ctl(sock, "stop")
            assert proc.wait(30) == 0, proc.stderr.read()
        finally:
            proc.kill()
            proc.wait()
        assert dsp.wait_event(state="ENABLED")
