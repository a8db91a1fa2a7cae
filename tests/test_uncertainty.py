"""The uncertainty set (rtctl/studies/uncertainty.py): parsing, Latin-hypercube samples, variants."""

from __future__ import annotations

import copy
import math

import pytest
import yaml

from conftest import CONFIGS, run_cli, shipped_config
from rtctl.config import parse_config
from rtctl.core.schema import ConfigError, load_yaml
from rtctl.reference.scenario import load_scenario
from rtctl.studies.uncertainty import PARAMETERS, apply_variant, latin_hypercube, nominal_variant

REQUIRED = ("rated_flow_l_min", "valve_null_bias_ma", "spool_time_constant_ms", "bulk_modulus_pa",
            "mass_kg", "damping_n_s_per_m", "spring_n_per_m", "leakage_m5_per_n_s",
            "supply_pressure_bar", "coulomb_friction_n", "noise_std_mm", "delay_samples",
            "disturbance_scale")


def raw_testbed() -> dict:
    """The shipped testbed.yaml as the project's YAML loader reads it (7e8 is a float)."""
    return copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))


def test_default_set_covers_every_parameter_with_a_basis():
    uset = shipped_config().uncertainty
    assert set(REQUIRED) <= set(uset.names)
    by_name = {r.name: r for r in uset.ranges}
    flow = by_name["rated_flow_l_min"]
    assert flow.kind == "factor" and flow.low <= 0.6 and flow.high >= 1.4
    assert all(r.basis.strip() for r in uset.ranges)


def test_same_seed_same_samples_and_strata_are_covered():
    cfg, sc = shipped_config(), load_scenario("step")
    a = latin_hypercube(cfg, sc, 20, seed=3)
    b = latin_hypercube(cfg, sc, 20, seed=3)
    c = latin_hypercube(cfg, sc, 20, seed=4)
    assert [dict(v.values) for v in a] == [dict(v.values) for v in b]
    assert [dict(v.values) for v in a] != [dict(v.values) for v in c]
    flows = sorted(v.factors["rated_flow_l_min"] for v in a)
    # Latin hypercube: exactly one sample in each of the 20 strata of [0.6, 1.4)
    strata = [int((f - 0.6) / 0.8 * 20) for f in flows]
    assert strata == list(range(20))
    assert {v.values["delay_samples"] for v in a} == {0.0, 1.0}


def test_a_variant_changes_the_world_and_never_the_model():
    cfg, sc = shipped_config(), load_scenario("step")
    v = latin_hypercube(cfg, sc, 4, seed=1)[0]
    cfg2, sc2 = apply_variant(cfg, sc, v)
    assert cfg2.model == cfg.model and cfg2.controllers == cfg.controllers
    assert cfg2.plant != cfg.plant
    ratio = cfg2.plant.area_gradient_m / cfg.plant.area_gradient_m
    assert ratio == pytest.approx(v.factors["rated_flow_l_min"], rel=1e-12)
    assert cfg2.plant.supply_pressure_pa == pytest.approx(v.values["supply_pressure_bar"] * 1e5)
    assert cfg2.plant.valve_null_bias_a == pytest.approx(v.values["valve_null_bias_ma"] * 1e-3)
    assert cfg2.plant.static_friction_n / cfg2.plant.coulomb_friction_n == pytest.approx(
        cfg.plant.static_friction_n / cfg.plant.coulomb_friction_n)
    assert cfg2.encoder.noise_std_m == pytest.approx(v.values["noise_std_mm"] * 1e-3)
    assert cfg2.encoder.delay_samples == int(v.values["delay_samples"])
    scale = v.values["disturbance_scale"]
    assert sc2.disturbance.constant_n == pytest.approx(sc.disturbance.constant_n * scale)
    nominal_cfg, nominal_sc = apply_variant(cfg, sc, nominal_variant(cfg))
    assert nominal_cfg.plant == cfg.plant and nominal_sc == sc and nominal_cfg.encoder == cfg.encoder


@pytest.mark.parametrize("entry, needle", [
    ({"no_such_parameter": {"factor": [0.9, 1.1], "basis": "x"}}, "unknown parameter"),
    ({"mass_kg": {"factor": [1.2, 1.1], "basis": "x"}}, "low <= high"),
    ({"mass_kg": {"factor": [0.9, 1.1]}}, "basis: missing"),
    ({"mass_kg": {"factor": [0.9, 1.1], "range": [3, 4], "basis": "x"}}, "exactly one"),
    ({"mass_kg": {"factor": [-1, 1.1], "basis": "x"}}, ">= 0"),
    ({"delay_samples": {"range": [0, 1.5], "basis": "x"}}, "whole numbers"),
    ({"delay_samples": {"factor": [0, 2], "basis": "x"}}, "exactly one of range"),
    ({"mass_kg": {"factor": [0.9, 1e300], "basis": "x"}}, "plausible"),
    ({"mass_kg": {"factor": [0.9, 1.1], "basis": "x", "typo": 1}}, "unknown key"),
])
def test_bad_set_is_one_line_naming_the_key(entry, needle):
    data = raw_testbed()
    data["uncertainty"] = entry
    with pytest.raises(ConfigError, match=needle) as err:
        parse_config(data, "t.yaml")
    assert "\n" not in str(err.value) and "uncertainty" in str(err.value)


def test_check_config_rejects_a_bad_set(tmp_path):
    data = raw_testbed()
    data["uncertainty"] = copy.deepcopy(data["uncertainty"])
    data["uncertainty"]["rated_flow_l_min"]["factor"] = [1.4, 0.6]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    proc = run_cli("check-config", str(bad))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "uncertainty.rated_flow_l_min.factor" in proc.stderr


def test_every_parameter_applies():
    """Each parameter's nominal value read back through its own `put` is unchanged."""
    cfg, sc = shipped_config(), load_scenario("step")
    from rtctl.studies.uncertainty import World
    w = World(cfg.plant, cfg.encoder, sc.disturbance)
    for name, p in PARAMETERS.items():
        nominal = p.get(w)
        assert math.isfinite(nominal)
        back = p.put(w, nominal)
        assert p.get(back) == pytest.approx(nominal, rel=1e-12, abs=1e-15), name
