"""configs/serial-dsp.yaml and configs/can-dsp.yaml: testbed.yaml plus a working driver section."""

from __future__ import annotations

import pytest

from rtctl.drivers.wire import protocol
from rtctl.drivers.registry import make_driver
from rtctl.config import load_config
from tests.conftest import CONFIGS
from support.dsp import DspProcess


@pytest.mark.parametrize("name, driver", [("serial-dsp.yaml", "serial"), ("can-dsp.yaml", "can")])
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
