"""The config's table of sections (rtctl/config/sections.py): each section parsed once into a
frozen object, every one of them validated by `rtctl check-config`, and the config below
the controllers' users, above the controllers' gain types."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys

import pytest
import yaml

from conftest import CONFIGS, ROOT, run_main, shipped_config
from rtctl.config import SECTIONS, Config, parse_config
from rtctl.core.schema import ConfigError, load_yaml

SECTION_NAMES = [s.name for s in SECTIONS]


def shipped_data() -> dict:
    return copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))


def test_config_has_one_typed_field_per_section_in_table_order():
    names = [f.name for f in dataclasses.fields(Config)]
    assert names == ["source", *SECTION_NAMES, "raw"]
    assert {"loop", "plant", "model", "limits", "encoder", "controllers", "driver", "uncertainty",
            "safety", "daemon", "telemetry"} <= set(SECTION_NAMES)
    assert len(set(SECTION_NAMES)) == len(SECTION_NAMES)


@pytest.mark.parametrize("name", SECTION_NAMES)
def test_check_config_refuses_a_bad_key_in_every_section(tmp_path, name):
    """One unknown key in the section: exit 2 and one line that names it, for each section
    the table holds (a new section is covered without a test edit)."""
    data = shipped_data()
    data[name] = {**(data.get(name) or {}), "bogus_key": 1}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = run_main("check-config", str(path))
    assert proc.returncode == 2, proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{name}.bogus_key" in lines[0], proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize("name", [s.name for s in SECTIONS if s.required])
def test_a_required_section_left_out_is_named(name):
    data = shipped_data()
    del data[name]
    with pytest.raises(ConfigError, match=rf"^x\.yaml: {name}: missing"):
        parse_config(data, "x.yaml")


def _frozen_objects(value, seen=None):
    """`value` and every dataclass reachable from its fields."""
    seen = [] if seen is None else seen
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        seen.append(value)
        for f in dataclasses.fields(value):
            _frozen_objects(getattr(value, f.name), seen)
    elif isinstance(value, tuple):
        for item in value:
            _frozen_objects(item, seen)
    return seen


def test_every_parsed_object_is_frozen():
    cfg = shipped_config()
    objects = _frozen_objects(cfg)
    assert len(objects) > len(SECTION_NAMES)   # the sections and what they hold (gains, observer, ...)
    for obj in objects:
        first = dataclasses.fields(obj)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, first, getattr(obj, first))
    with pytest.raises(TypeError):
        cfg.driver.options["port"] = "/dev/null"   # type: ignore[index]
    with pytest.raises(TypeError):
        cfg.raw["loop"] = {}   # type: ignore[index]


def test_sections_read_once_are_what_the_runtime_uses():
    """The daemon's, the safety monitor's and the telemetry writer's settings are the
    config's typed sections themselves, not a second reading of the file."""
    from rtctl.runtime.safety import SafetyMonitor

    cfg = shipped_config()
    assert SafetyMonitor(cfg, cfg.loop.period_s).cfg is cfg.safety
    assert cfg.daemon.fallback_controller == "pid" and cfg.telemetry.ring_records == 16384
    assert list(cfg.controllers) == ["pid", "smc-sob", "smc-sdob"]
    assert cfg.controllers["pid"] is cfg.controllers.pid
    with pytest.raises(KeyError):
        _ = cfg.controllers["lqr"]


def test_a_bound_from_another_section_names_both_keys():
    data = shipped_data()
    data["plant"]["stroke_mm"] = 50.0
    with pytest.raises(ConfigError, match=r"safety.soft_stroke_max_mm: must be <= 50 \(plant.stroke_mm\)"):
        parse_config(data, "x.yaml")
    data["model"] = {"stroke_mm": 50.0}
    data["plant"]["stroke_mm"] = 75.0
    with pytest.raises(ConfigError, match=r"safety.soft_stroke_max_mm: must be <= 50 \(model.stroke_mm\)"):
        parse_config(data, "x.yaml")
    data = shipped_data()
    data["loop"]["rate_hz"] = 10_000.0
    with pytest.raises(ConfigError, match=r"daemon.spin_us: must be shorter than the loop period \(100 us"):
        parse_config(data, "x.yaml")


def _modules_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return set(out.stdout.split())


def test_the_config_imports_nothing_above_it():
    """Loading a config (even a CAN one) imports no simulator, scenario, sampling or runtime module."""
    loaded = _modules_after("from rtctl.config import load_config; load_config('can-dsp')")
    above = {"rtctl.hil", "rtctl.reference.scenario", "rtctl.studies.uncertainty", "rtctl.runtime.safety", "rtctl.runtime.rt_os",
             "rtctl.runtime.loop", "rtctl.runtime.supervisor", "rtctl.studies.hil_run", "rtctl.daemon.service", "rtctl.telemetry.writer"}
    assert not {m for m in loaded if m in above or m.startswith("rtctl.hil.")}


def test_the_controllers_do_not_import_the_config():
    """Not at run time, and not for a type either: the controllers sit below the config."""
    import ast

    loaded = _modules_after("import rtctl.controllers, rtctl.controllers.pid, rtctl.controllers.smc")
    assert not {m for m in loaded if m == "rtctl.config" or m.startswith("rtctl.config.")}
    for path in sorted((ROOT / "rtctl" / "controllers").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not [n for n in names if n == "rtctl.config" or n.startswith("rtctl.config.")], path.name


def test_the_sampling_side_applies_every_parameter_the_set_may_name():
    from rtctl.config import UNCERTAIN_PARAMETERS
    from rtctl.studies.uncertainty import PARAMETERS

    assert tuple(PARAMETERS) == tuple(UNCERTAIN_PARAMETERS)
