"""Config fuzzing: random mutations of the shipped configs load, or fail with one clear line.

In process, the whole of what a run reads is validated (every section, every controller
built, the loopback plant made) for many examples; a few mutated files go through the
CLI as a user runs it, where a bad file must give exit 2 and one line, never a traceback.
"""

from __future__ import annotations

import copy
import math
import random
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import CONFIGS, build_controller, examples, run_cli
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.config import load_config
from rtctl.reference.scenario import load_scenario, make_reference
from rtctl.core.schema import ConfigError, load_yaml

CONFIG_FILES = ("testbed.yaml", "serial-dsp.yaml", "can-dsp.yaml")
SCENARIO_FILES = tuple(sorted(p.name for p in (CONFIGS / "scenarios").glob("*.yaml")))
FUZZ = settings(max_examples=examples(150))

NASTY: tuple[Any, ...] = (None, True, False, 0, -1, 1, 3, 10**30, -1e-300, 1e308, math.nan, math.inf,
                          -math.inf, "", "abc", "pid", "12", [], [1, 2], ["watchdog"], {}, {"x": 1},
                          0.5, -0.5, 1000.0)


def load_everything(path: Path) -> None:
    """What a run reads of a config: raises ConfigError, and nothing else, for a bad one."""
    cfg = load_config(path)   # every section (safety, daemon, telemetry too)
    for name in cfg.controllers:
        build_controller(name, cfg, cfg.loop.period_s)
    LoopbackDriver(cfg.plant, cfg.encoder, cfg.loop.period_s).open()


def load_scenario_fully(path: Path) -> None:
    sc = load_scenario(str(path), load_config(CONFIGS / "testbed.yaml").plant.stroke_m)
    make_reference(sc.reference, 1e-3)


def paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into nested mappings and lists."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out.extend(paths(v, prefix + (k,)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out.extend(paths(v, prefix + (i,)))
    return out


def mutate(data: dict, rng: random.Random, n: int) -> dict:
    """n random edits: delete, replace (nasty value or scaled number), rename, add a key."""
    data = copy.deepcopy(data)
    for _ in range(n):
        all_paths = paths(data)
        if not all_paths:
            break
        p = rng.choice(all_paths)
        parent = data
        for key in p[:-1]:
            parent = parent[key]
        key = p[-1]
        op = rng.randrange(5)
        old = parent[key]
        if op == 0:
            del parent[key]
        elif op == 1:
            parent[key] = copy.deepcopy(rng.choice(NASTY))
        elif op == 2 and isinstance(old, (int, float)) and not isinstance(old, bool):
            parent[key] = old * rng.choice((-1.0, 0.0, 0.1, 0.999, 1.001, 10.0, 1e6))
        elif op == 3 and isinstance(parent, dict):
            parent[f"{key}x"] = parent.pop(key)
        elif isinstance(parent, dict):
            parent[f"extra_{rng.randrange(100)}"] = rng.choice(NASTY)
        else:
            parent.append(rng.choice(NASTY))
    return data


def mutate_text(text: str, rng: random.Random, n: int) -> str:
    chars = list(text)
    for _ in range(n):
        i = rng.randrange(len(chars) + 1)
        op = rng.randrange(3)
        if op == 0 and i < len(chars):
            del chars[i]
        elif op == 1:
            chars.insert(i, rng.choice(":-[]{}#&*!|>'\"%@`\t\n ,?0e."))
        elif i < len(chars):
            chars[i] = rng.choice("0123456789.-eE: x\n")
    return "".join(chars)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A copy of configs/ (so `extends:` resolves) that the tests overwrite."""
    d = tmp_path_factory.mktemp("fuzz")
    for name in CONFIG_FILES:
        shutil.copy(CONFIGS / name, d / name)
    (d / "scenarios").mkdir()
    return d


def assert_one_clear_line(exc: ConfigError, path: Path) -> None:
    """One line that names a file: the one given, or the one its `extends:` names."""
    msg = str(exc)
    assert msg and "\n" not in msg and len(msg) < 400, msg
    assert msg.startswith(str(path.parent)), msg


def write_case(workdir: Path, name: str, seed: int, n: int, text_level: bool) -> Path:
    rng = random.Random(seed)
    target = workdir / f"mut-{name}"
    if text_level:
        target.write_text(mutate_text((CONFIGS / name).read_text(), rng, n), encoding="utf-8")
    else:
        data = dict(load_yaml(CONFIGS / name))
        target.write_text(yaml.safe_dump(mutate(data, rng, n), sort_keys=False), encoding="utf-8")
    return target


@FUZZ
@given(name=st.sampled_from(CONFIG_FILES), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3),
       text_level=st.booleans())
def test_mutated_configs_load_or_fail_with_one_line(workdir, name, seed, n, text_level):
    target = write_case(workdir, name, seed, n, text_level)
    try:
        load_everything(target)
    except ConfigError as exc:
        assert_one_clear_line(exc, target)


@settings(max_examples=examples(60))
@given(name=st.sampled_from(SCENARIO_FILES), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3),
       text_level=st.booleans())
def test_mutated_scenarios_load_or_fail_with_one_line(workdir, name, seed, n, text_level):
    rng = random.Random(seed)
    target = workdir / "scenarios" / f"mut-{name}"
    src = CONFIGS / "scenarios" / name
    if text_level:
        target.write_text(mutate_text(src.read_text(), rng, n), encoding="utf-8")
    else:
        target.write_text(yaml.safe_dump(mutate(dict(load_yaml(src)), rng, n), sort_keys=False),
                          encoding="utf-8")
    try:
        load_scenario_fully(target)
    except ConfigError as exc:
        assert_one_clear_line(exc, target)


def test_the_fuzzer_reaches_both_outcomes(workdir):
    """The mutations are neither all harmless nor all fatal (else the test above proves little)."""
    ok = bad = 0
    for seed in range(60):
        target = write_case(workdir, "testbed.yaml", seed, 1, seed % 2 == 0)
        try:
            load_everything(target)
            ok += 1
        except ConfigError:
            bad += 1
    assert ok >= 5 and bad >= 20


# Chosen so that some load and some do not (checked in the test).
CLI_CASES = [("testbed.yaml", s, 1, s % 3 == 0) for s in range(8)] + [("serial-dsp.yaml", 11, 2, False)]


def test_cli_check_config_exit_0_or_2_with_one_line(workdir):
    outcomes = set()
    for i, (name, seed, n, text_level) in enumerate(CLI_CASES):
        target = write_case(workdir, name, seed, n, text_level)
        case = workdir / f"cli-{i}-{name}"
        target.rename(case)
        try:
            load_everything(case)
            expect = 0
        except ConfigError:
            expect = 2
        proc = run_cli("check-config", str(case), timeout=60)
        assert "Traceback" not in proc.stderr
        assert proc.returncode == expect, (case.read_text(), proc.stdout, proc.stderr)
        if expect == 2:
            assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("rtctl: ")
        else:
            assert ": ok (" in proc.stdout
        outcomes.add(expect)
    assert outcomes == {0, 2}


def test_cli_hil_on_a_mutated_config_runs_or_fails_with_one_line(workdir):
    for i, seed in enumerate((2, 5)):
        target = write_case(workdir, "testbed.yaml", seed, 1, False)
        case = workdir / f"hil-{i}.yaml"
        target.rename(case)
        proc = run_cli("hil", "--config", str(case), "--duration-s", "0.3", "--json", timeout=60)
        assert "Traceback" not in proc.stderr
        assert proc.returncode in (0, 2, 4), proc.stderr
        if proc.returncode == 2:
            assert proc.stderr.count("\n") == 1
