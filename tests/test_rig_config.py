"""A rig's own config: a copied shipped config loads (`extends:` finds shipped names), `rtctl
init` writes one that loads, and identify's overlay names its base by a name that survives a
reinstall of the package. In process."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from conftest import run_captured
from rtctl.config import configs_dir, load_config, load_config_data
from rtctl.core.resources import extends_reference
from rtctl.core.schema import ConfigError


def run(capsys, *argv: str) -> tuple[int, str, str]:
    return run_captured(capsys, *argv)


@pytest.mark.parametrize("name", ["serial-dsp.yaml", "can-dsp.yaml"])
def test_a_copied_shipped_config_loads_outside_the_package(capsys, tmp_path, monkeypatch, name):
    """The issue's `cp <site>/rtctl/configs/serial-dsp.yaml rig.yaml; rtctl check-config rig.yaml`."""
    shutil.copy(configs_dir() / name, tmp_path / "rig.yaml")
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(capsys, "check-config", "rig.yaml")
    assert rc == 0 and "rig.yaml: ok" in out, err


def test_extends_takes_a_shipped_name_with_or_without_yaml_and_a_local_file_wins(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: testbed\nloop: {rate_hz: 2000}\n")
    assert load_config(tmp_path / "a.yaml").loop.rate_hz == 2000
    # a file of the shipped name beside the config is the user's and is found first
    (tmp_path / "testbed.yaml").write_text("extends: testbed.yaml\nloop: {rate_hz: 500}\n")
    (tmp_path / "b.yaml").write_text("extends: testbed.yaml\n")
    assert load_config(tmp_path / "b.yaml").loop.rate_hz == 500
    (tmp_path / "c.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(ConfigError, match=r"c.yaml: extends: nowhere.yaml: file not found \(neither beside"):
        load_config(tmp_path / "c.yaml")


def test_init_writes_a_config_that_loads_and_refuses_an_existing_one(capsys, tmp_path):
    rig = tmp_path / "rig.yaml"
    rc, out, err = run(capsys, "init", str(rig))
    assert rc == 0 and "driver: serial" in out, err
    assert "extends: testbed.yaml" in rig.read_text()
    rig.write_text(rig.read_text() + "# hand edit\n")
    rc, _, err = run(capsys, "init", str(rig), "--from", "can-dsp")
    assert rc == 2 and "exists; refusing to overwrite" in err and err.count("\n") == 1
    assert rig.read_text().endswith("# hand edit\n")
    rc, out, _ = run(capsys, "init", str(rig), "--from", "can-dsp", "--overwrite")
    assert rc == 0 and "driver: can" in out and "hand edit" not in rig.read_text()


def test_init_self_contained_has_every_value_and_no_extends(capsys, tmp_path):
    rig = tmp_path / "rig.yaml"
    assert run(capsys, "init", str(rig), "--from", "serial-dsp", "--self-contained")[0] == 0
    data = yaml.safe_load(rig.read_text())
    assert "extends" not in data
    shipped = configs_dir() / "serial-dsp.yaml"
    assert load_config_data(rig, (rig.resolve(),)) == load_config_data(shipped, (shipped.resolve(),))


def test_init_refuses_a_name_that_is_not_yaml(capsys, tmp_path):
    rc, _, err = run(capsys, "init", str(tmp_path / "rig.txt"))
    assert rc == 2 and "name it .yaml" in err and not (tmp_path / "rig.txt").exists()


def test_identify_overlays_name_a_shipped_base_by_name_and_a_users_file_by_relative_path(tmp_path):
    shipped = configs_dir() / "serial-dsp.yaml"
    assert extends_reference(shipped, tmp_path) == "serial-dsp.yaml"
    # shadowed by a file of that name in the overlay's directory: the path, which is unambiguous
    (tmp_path / "serial-dsp.yaml").write_text("extends: serial-dsp.yaml\n")
    ref = extends_reference(shipped, tmp_path)
    assert ref != "serial-dsp.yaml" and (tmp_path / ref).resolve() == shipped.resolve()
    (tmp_path / "sub").mkdir()
    user = tmp_path / "rig.yaml"
    user.write_text("extends: testbed\n")
    assert extends_reference(user, tmp_path / "sub") == str(Path("..") / "rig.yaml")

