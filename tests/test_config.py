"""Config loading: SI conversion, nominal-vs-plant separation, and one-line errors with exit 2."""

from __future__ import annotations

import copy
import math

import pytest
import yaml

from conftest import CONFIGS, run_cli
from rtctl.config import load_config, parse_config
from rtctl.core.schema import ConfigError, load_yaml


def base() -> dict:
    """The shipped config as a fresh, mutable mapping (read by the project's own YAML loader)."""
    return copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))


def test_testbed_loads_in_si(testbed_config):
    p = testbed_config.plant
    assert p.piston_area_m2 == pytest.approx(7.07e-4)
    assert p.supply_pressure_pa == pytest.approx(100.01e5)
    assert p.stroke_m == pytest.approx(0.075)
    assert p.rated_current_a == pytest.approx(0.020)
    # w and Kv are derived so that rated current gives the rated flow at P_L = 0.
    assert p.rated_flow_m3_s == pytest.approx(6.70e-3 / 60.0, rel=1e-12)
    assert p.max_speed_m_s == pytest.approx(0.158, abs=1e-3)
    assert p.hydraulic_natural_freq_rad_s == pytest.approx(2.8e3, rel=0.05)
    assert testbed_config.loop.period_s == pytest.approx(1e-3)
    assert testbed_config.limits.safe_current_a == 0.0


def test_model_defaults_to_plant_and_overrides_stay_separate():
    data = base()
    assert parse_config(data, "x").model == parse_config(data, "x").plant
    data["model"] = {"mass_kg": 4.0}
    cfg = parse_config(data, "x")
    assert cfg.model.mass_kg == 4.0
    assert cfg.plant.mass_kg == pytest.approx(3.37)
    assert cfg.model.piston_area_m2 == cfg.plant.piston_area_m2
    data["model"] = {}
    data["plant"]["mass_kg"] = 5.0
    cfg = parse_config(data, "x")
    assert cfg.plant.mass_kg == 5.0 and cfg.model.mass_kg == 5.0


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d["plant"].update(mass_kgg=3.0), "plant.mass_kgg: unknown key"),
    (lambda d: d["plant"].pop("mass_kg"), "plant.mass_kg: missing"),
    (lambda d: d["plant"].update(mass_kg="heavy"), "plant.mass_kg: must be a number"),
    (lambda d: d["plant"].update(mass_kg=-1.0), "plant.mass_kg: must be > 0"),
    (lambda d: d["plant"].update(mass_kg=float("nan")), "plant.mass_kg: must be finite"),
    (lambda d: d["loop"].update(rate_hz=True), "loop.rate_hz: must be a number"),
    (lambda d: d["limits"].update(safe_current_ma=50.0), "limits.safe_current_ma: must lie within"),
    (lambda d: d["controllers"].update(lqr={}), "controllers.lqr: unknown controller"),
    (lambda d: d["controllers"]["pid"].update(kp="2"), "controllers.pid.kp: must be a number"),
    (lambda d: d.update(plant=[1, 2]), "plant: must be a mapping"),
    (lambda d: d.update(extra=1), "extra: unknown key"),
    (lambda d: d.update(driver={"type": "usb"}), "driver.type: must be one of"),
])
def test_bad_config_names_key_and_problem(mutate, needle):
    data = base()
    mutate(data)
    with pytest.raises(ConfigError) as info:
        parse_config(data, "bad.yaml")
    msg = str(info.value)
    assert msg.startswith("bad.yaml: ") and needle in msg
    assert "\n" not in msg


def test_missing_file_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: line \d+: invalid YAML"):
        load_config(bad)


def test_cli_bad_key_is_one_line_exit_2(tmp_path):
    data = base()
    data["plant"]["bulk_modulus"] = 7e8
    broken = tmp_path / "broken.yaml"
    broken.write_text(yaml.safe_dump(data))
    for args in (("check-config", str(broken)), ("hil", "--scenario", "step", "--config", str(broken))):
        proc = run_cli(*args)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "plant.bulk_modulus: unknown key" in lines[0]
        assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_check_config_ok():
    proc = run_cli("check-config", str(CONFIGS / "testbed.yaml"), "--scenario", "step")
    assert proc.returncode == 0, proc.stderr
    assert "ok" in proc.stdout


def test_scenario_errors(tmp_path):
    from rtctl.reference.scenario import load_scenario

    s = load_scenario("step", 0.075)
    assert s.step is not None and math.isclose(s.step.target_m - s.step.y0_m, 0.0375)
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    bad = tmp_path / "s.yaml"
    bad.write_text(yaml.safe_dump({"duration_s": 1.0, "initial_position_mm": 90.0,
                                   "reference": {"type": "hold", "position_mm": 10.0},
                                   "evaluation": {"kind": "tracking"}}))
    with pytest.raises(ConfigError, match="initial_position_mm: must lie within the stroke"):
        load_scenario(str(bad), 0.075)


def test_extends_merges_sections_and_rejects_cycles(tmp_path):
    child = tmp_path / "child.yaml"
    child.write_text(f"extends: {CONFIGS / 'testbed.yaml'}\nloop:\n  rate_hz: 2000\nplant:\n  mass_kg: 4.0\n")
    cfg = load_config(child)
    assert cfg.loop.rate_hz == 2000 and cfg.plant.mass_kg == 4.0
    assert cfg.plant.piston_area_m2 == pytest.approx(7.07e-4)  # the rest of plant: from the base
    loop_a, loop_b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    loop_a.write_text("extends: b.yaml\n")
    loop_b.write_text("extends: a.yaml\n")
    with pytest.raises(ConfigError, match="includes itself"):
        load_config(loop_a)
    orphan = tmp_path / "orphan.yaml"
    orphan.write_text("extends: gone.yaml\n")
    with pytest.raises(ConfigError, match=r"orphan.yaml: extends: gone.yaml: file not found"):
        load_config(orphan)
