"""Hostile configs and scenarios: absurd values are refused by the loader with one line naming
the key (exit 2 from `check-config`), and whatever the loader accepts runs and ends.

The regression tests reproduce issue 11's rows 1 (a scenario that is a device), 6-7
(physically impossible plant, limit, loop and scenario values), 10 (a bad CSV profile) and
11 (bad `driver:` options). The fuzz tests walk every plant, limit, loop, encoder and
scenario key with extreme values: each case must either be a ConfigError of one line naming
that key, or a HIL run of the accepted values that finishes (its sub-step count bounded by
rtctl.core.params.MAX_SUBSTEPS_PER_PERIOD, so its wall time is bounded too).
"""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import CONFIGS, examples, hostile, run_cli, run_main
from rtctl.config import parse_config
from rtctl.hil.plant.hydraulics import Plant
from rtctl.reference.scenario import load_scenario
from rtctl.core.schema import ConfigError, load_yaml
from rtctl.studies.hil_run import run_hil

HOSTILE = settings(max_examples=examples(150))
# A fuzzed run simulates this long; with the sub-step bound it takes well under a second at 1 kHz.
RUN_S = 0.3
# Wall-time bound of one such run: the sub-step bound (1000 per period, ~4 us each) makes
# RUN_S at 1 kHz at most ~1.2 s of CPU; a loaded 2-core host may stretch that several-fold.
RUN_WALL_BOUND_S = 60.0

# A 5000-digit integer: YAML and repr() refuse to write it, so it is spliced into the text.
HUGE_INT = "__HUGE_INT__"
EXTREMES = st.one_of(
    st.sampled_from([0, -1, 1e-300, -1e-300, 1e-12, 1e12, 1e300, 1e308, -1e308, 10**30, HUGE_INT,
                     math.nan, math.inf, -math.inf, True, "1e3", None, [], {}]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(10**40), max_value=10**40))


def shipped_data() -> dict[str, Any]:
    return copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))


def dump(data: dict[str, Any]) -> str:
    return yaml.safe_dump(data, sort_keys=False).replace(HUGE_INT, "9" * 5000)


def write(tmp: Path, data: dict[str, Any], name: str = "c.yaml") -> Path:
    p = tmp / name
    p.write_text(dump(data))
    return p


def assert_exit_2_naming(proc, key: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stderr.count("\n") == 1 and key in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


# --- rows 6 and 7: physically impossible values ---------------------------------------------

@pytest.mark.parametrize("section, key, value", [
    ("plant", "bulk_modulus_pa", 1e300),
    ("plant", "bulk_modulus_pa", 7e11),
    ("plant", "mass_kg", 1e308),
    ("limits", "current_limit_ma", 1e9),
    ("loop", "rate_hz", 1e-9),
])
def test_check_config_refuses_impossible_values(tmp_path, section, key, value):
    data = shipped_data()
    data[section][key] = value
    assert_exit_2_naming(run_main("check-config", str(write(tmp_path, data))), f"{section}.{key}")


def test_current_limit_bound_is_the_protocols_current_range():
    from rtctl.drivers.wire.protocol import COMMAND

    data = shipped_data()
    top = COMMAND.field("current").maximum * 1e3
    data["limits"]["current_limit_ma"] = top
    parse_config(data, "x")
    data["limits"]["current_limit_ma"] = top * 1.001
    with pytest.raises(ConfigError, match="limits.current_limit_ma: must be <="):
        parse_config(data, "x")


def test_a_stiff_plant_within_every_key_bound_is_refused_by_the_substep_bound(tmp_path):
    """Each key plausible, the set too stiff for the loop: the plant's sub-step bound refuses it."""
    data = shipped_data()
    data["plant"].update(bulk_modulus_pa=3e9, total_volume_m3=1e-7, mass_kg=0.01)
    cfg_err = None
    try:
        parse_config(data, "x")
    except ConfigError as exc:
        cfg_err = str(exc)
    assert cfg_err is not None and cfg_err.startswith("x: plant: needs") and "sub-steps" in cfg_err
    proc = run_main("hil", "--config", str(write(tmp_path, data)), "--duration-s", "0.5")
    assert_exit_2_naming(proc, "plant: needs")


def test_plant_refuses_more_substeps_than_its_bound(testbed_config):
    from rtctl.core.params import MAX_SUBSTEPS_PER_PERIOD

    p = testbed_config.plant
    Plant(p, period_s=1e-3)  # the test bed: ~13 sub-steps per ms
    with pytest.raises(ValueError, match=f"at most {MAX_SUBSTEPS_PER_PERIOD}"):
        Plant(p, period_s=1.0)


@pytest.mark.parametrize("reference, key", [
    ({"type": "sine", "center_mm": 500.0, "amplitude_mm": 10.0, "frequency_hz": 0.2}, "center_mm"),
    ({"type": "sine", "center_mm": 37.5, "amplitude_mm": 50.0, "frequency_hz": 0.2}, "amplitude_mm"),
    ({"type": "setpoints", "times_s": [0.0, 1.0], "positions_mm": [10.0, 900.0], "transition_s": 0.5},
     "reference.positions_mm[1]"),
])
def test_scenario_positions_beyond_the_stroke_are_refused(tmp_path, reference, key):
    sc = dict(load_yaml(CONFIGS / "scenarios" / "tracking.yaml"))
    sc["reference"] = reference
    path = write(tmp_path, sc, "s.yaml")
    proc = run_main("check-config", str(CONFIGS / "testbed.yaml"), "--scenario", str(path))
    assert_exit_2_naming(proc, key)


# --- rows 1 and 10: files that are not what they claim ----------------------------------------

def test_scenario_that_is_a_device_or_a_fifo_is_refused_without_reading(tmp_path):
    """In a subprocess limited to 1 GB: a loader that reads /dev/zero fills memory in seconds."""
    fifo = tmp_path / "f.yaml"
    os.mkfifo(fifo)
    for path in ("/dev/zero", str(fifo)):
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-c", "import resource, sys\n"
             "resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))\n"
             "from rtctl.reference.scenario import load_scenario\n"
             "from rtctl.core.schema import ConfigError\n"
             "try:\n    load_scenario(sys.argv[1], 0.075)\nexcept ConfigError as e:\n    print(e)",
             path], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 0 and "not a regular file" in proc.stdout, proc.stderr[-300:]
        assert time.monotonic() - t0 < 20.0


def test_oversized_scenario_is_refused(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (5 * 1024 * 1024) + "\n")
    with pytest.raises(ConfigError, match="limit"):
        load_scenario(str(big), 0.075)


def test_csv_profile_with_a_bad_header_is_a_scenario_error(tmp_path):
    (tmp_path / "p.csv").write_text("time,pos\n0,10\n1,20\n")
    sc = {"name": "csv", "duration_s": 2.0, "initial_position_mm": 10.0,
          "reference": {"type": "csv", "path": "p.csv", "omega_rad_s": 30.0},
          "evaluation": {"kind": "tracking"}}
    path = write(tmp_path, sc, "s.yaml")
    assert_exit_2_naming(run_main("hil", "--scenario", str(path)), "header must be")
    (tmp_path / "p.csv").write_text("time_s,position_mm\n0,10\n1," + "9" * 5000 + "\n")
    assert_exit_2_naming(run_main("hil", "--scenario", str(path)), "non-finite")
    (tmp_path / "p.csv").write_text("time_s,position_mm\n0,10\n1,900\n")
    assert_exit_2_naming(run_main("hil", "--scenario", str(path)), "reference.path (row 2)")


def test_a_5000_digit_integer_in_a_config_is_one_line(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text((CONFIGS / "testbed.yaml").read_text().replace("mass_kg: 3.37", "mass_kg: " + "9" * 5000))
    assert_exit_2_naming(run_main("check-config", str(p)), "c.yaml")


# --- row 11: driver options ---------------------------------------------------------------------

@pytest.mark.parametrize("driver, key", [
    ({"type": "serial", "port": "/dev/ttyUSB0", "baud": -5}, "driver.baud"),
    ({"type": "serial", "port": "/dev/ttyUSB0", "bauds": 9600}, "driver.bauds"),
    ({"type": "can", "interface": "virtual", "channel": "x", "node_id": 999}, "driver.node_id"),
    ({"type": "serial", "port": "/dev/ttyUSB0", "baud": 10**9}, "driver.baud"),
    ({"type": "loopback", "port": "/dev/ttyUSB0"}, "driver.port"),
    ({"type": "loopback", "watchdog_s": 0.0}, "driver.watchdog_s"),
    ({"type": "loopback", "plant": "testbed"}, "driver.plant"),     # the run's, not the section's
])
def test_check_config_validates_driver_options(tmp_path, driver, key):
    data = shipped_data()
    data["driver"] = driver
    assert_exit_2_naming(run_main("check-config", str(write(tmp_path, data))), key)


def test_driver_options_are_checked_without_opening_anything(tmp_path):
    data = shipped_data()
    data["driver"] = {"type": "serial", "port": str(tmp_path / "no-such-tty"), "baud": 115200}
    proc = run_main("check-config", str(write(tmp_path, data)))
    assert proc.returncode == 0 and "driver: serial" in proc.stdout, proc.stderr
    data["driver"] = {"type": "loopback", "watchdog_s": 0.2}      # the loopback's own option
    proc = run_main("check-config", str(write(tmp_path, data)))
    assert proc.returncode == 0 and "driver: loopback" in proc.stdout, proc.stderr


# --- fuzz: every key, extreme values --------------------------------------------------------------

CONFIG_KEYS = ([("plant", k) for k in shipped_data()["plant"]] + [("limits", k) for k in shipped_data()["limits"]]
               + [("loop", "rate_hz")] + [("encoder", k) for k in shipped_data()["encoder"]])


def run_bounded(cfg, scenario, duration_s: float = RUN_S) -> None:
    t0 = time.monotonic()
    run = run_hil(cfg, scenario, "pid", duration_s=duration_s)
    wall = time.monotonic() - t0
    assert run.result.cycles <= round(duration_s * cfg.loop.rate_hz) + 1
    assert wall < RUN_WALL_BOUND_S, f"{wall:.1f} s for {duration_s} s simulated"


@HOSTILE
@given(key=st.sampled_from(CONFIG_KEYS), value=EXTREMES)
def test_fuzz_config_keys(key, value):
    with hostile("config loader: plant/limits/loop/encoder keys"):
        data = shipped_data()
        data[key[0]][key[1]] = 9 ** 5240 if value == HUGE_INT else value  # ~5000 digits
        try:
            cfg = parse_config(data, "f.yaml")
        except ConfigError as exc:
            msg = str(exc)
            assert "\n" not in msg and len(msg) < 400 and msg.startswith("f.yaml: "), msg
            assert f"{key[0]}.{key[1]}" in msg or msg.startswith("f.yaml: plant: needs") \
                or (key[0] == "limits" and "limits." in msg), msg
            return
        try:  # what the run reads besides: safety (limits against the plant), the scenario
            scenario = load_scenario("tracking", cfg.plant.stroke_m)
            run_bounded(cfg, scenario)
        except ConfigError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 400, str(exc)


def scenario_keys() -> list[tuple[str, tuple]]:
    out = []
    for name in ("step", "tracking", "disturbance-step"):
        data = dict(load_yaml(CONFIGS / "scenarios" / f"{name}.yaml"))
        for section, body in data.items():
            if isinstance(body, dict):
                out += [(name, (section, k)) for k in body if k not in ("type", "kind")]
            elif section not in ("name", "description"):
                out.append((name, (section,)))
    return out


@HOSTILE
@given(case=st.sampled_from(scenario_keys()), value=EXTREMES)
def test_fuzz_scenario_keys(tmp_path_factory, testbed_config, case, value):
    with hostile("scenario loader: every key"):
        name, path = case
        data = copy.deepcopy(dict(load_yaml(CONFIGS / "scenarios" / f"{name}.yaml")))
        node = data
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        f = tmp_path_factory.mktemp("sc") / "s.yaml"
        f.write_text(dump(data))
        try:
            sc = load_scenario(str(f), testbed_config.plant.stroke_m)
        except ConfigError as exc:
            msg = str(exc)
            assert "\n" not in msg and len(msg) < 400 and msg.startswith(str(f)), msg
            return
        try:
            run_bounded(testbed_config, sc, min(sc.duration_s, 1.0))
        except ConfigError as exc:  # a duration that ends before the evaluation starts
            assert "duration" in str(exc) and "\n" not in str(exc)


def test_check_config_as_a_user_runs_it(tmp_path):
    """Row 6 in a fresh interpreter: `check-config` says which key, exit 2."""
    data = shipped_data()
    data["plant"]["bulk_modulus_pa"] = 1e300
    assert_exit_2_naming(run_cli("check-config", str(write(tmp_path, data)), timeout=60), "plant.bulk_modulus_pa")
