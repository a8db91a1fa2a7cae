"""`rtctl robustness` (rtctl/studies/robustness.py, rtctl/studies/robustness_report.py): one small campaign run
in this process, on a local pool and on a Dask LocalCluster gives bit-identical results; a
sample reruns alone exactly; the report, figures and a sample's config are written; bad
arguments and an unreachable scheduler give one line and the README's exit code."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import CONFIGS, run_cli, shipped_config
from rtctl.config import load_config
from rtctl.studies.robustness import make_tasks, run_campaign, run_task, select_variant
from rtctl.studies.variant_export import write_variant
from rtctl.studies.robustness_report import COUNTS, aggregate, fmt, percentile, text_table
from rtctl.reference.scenario import load_scenario
from rtctl.studies.uncertainty import apply_variant

SAMPLES, SEED = 16, 5
CONTROLLERS = ("pid", "smc-sdob")

# The shipped step, shortened so that 3 campaigns of 34 runs stay quick.
SHORT_STEP = """\
name: short-step
description: the shipped step (min-snap 18.75 -> 56.25 mm), 1.2 s
duration_s: 1.2
initial_position_mm: 18.75
reference: {type: minsnap-step, from_mm: 18.75, to_mm: 56.25, start_s: 0.1, duration_s: 0.55}
disturbance: {constant_n: 150.0, sine_amplitude_n: 80.0, sine_frequency_hz: 0.3,
              turbulence_rms_n: 40.0, turbulence_bandwidth_hz: 8.0, seed: 11}
evaluation: {kind: step, final_window_s: 0.3}
"""


@pytest.fixture(scope="module")
def short_step(tmp_path_factory):
    p = tmp_path_factory.mktemp("scen") / "short-step.yaml"
    p.write_text(SHORT_STEP)
    return p


@pytest.fixture(scope="module")
def serial(short_step):
    cfg = shipped_config()
    return run_campaign(cfg, [load_scenario(str(short_step))], CONTROLLERS, SAMPLES, SEED, workers=1)


def test_pool_and_dask_give_the_serial_results_bit_for_bit(serial, short_step, tmp_path):
    pytest.importorskip("distributed")
    cfg = shipped_config()
    sc = [load_scenario(str(short_step))]
    pooled = run_campaign(cfg, sc, CONTROLLERS, SAMPLES, SEED, workers=2)
    # the LocalCluster in a process of its own: see tests/dask_campaign.py
    out = tmp_path / "dask.pkl"
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("dask_campaign.py")),
                           str(CONFIGS / "testbed.yaml"), str(short_step), ",".join(CONTROLLERS),
                           str(SAMPLES), str(SEED), str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    on_dask = SimpleNamespace(**pickle.loads(out.read_bytes()))
    for key, runs in serial.runs.items():
        assert [r["variant"] for r in runs] == list(range(SAMPLES))
        # == on floats: bit-identical, not close
        assert pooled.runs[key] == runs, key
        assert on_dask.runs[key] == runs, key
    assert pooled.nominal == serial.nominal == on_dask.nominal
    # the samples differ from each other and from the nominal plant: the test compares something
    errs = [r["max_abs_error_mm"] for r in serial.runs[("short-step", "pid")]]
    assert len(set(errs)) == SAMPLES and serial.nominal[("short-step", "pid")]["max_abs_error_mm"] not in errs


def test_a_sample_reruns_alone_exactly(serial, short_step):
    cfg = shipped_config()
    sc = load_scenario(str(short_step))
    for k in (0, 7, SAMPLES - 1):
        v = select_variant(cfg, sc, str(k), SAMPLES, SEED)
        assert v.index == k
        for task in make_tasks(cfg, sc, CONTROLLERS, [v]):
            assert run_task(task) == serial.runs[(sc.name, task.controller)][k]
    nominal = select_variant(cfg, sc, "nominal", SAMPLES, SEED)
    for task in make_tasks(cfg, sc, CONTROLLERS, [nominal]):
        assert run_task(task) == serial.nominal[(sc.name, task.controller)]


def test_cli_variant_prints_the_campaigns_sample(serial, short_step):
    import json

    p = run_cli("robustness", "--scenario", str(short_step), "--controller", "pid", "--samples",
                str(SAMPLES), "--seed", str(SEED), "--variant", "3", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["sample"] == 3 and out["factors"]["rated_flow_l_min"] > 0
    assert out["runs"] == [json.loads(json.dumps(serial.runs[("short-step", "pid")][3]))]


def test_aggregate_counts_percentiles_and_the_worst_sample(serial):
    agg = aggregate(serial)
    assert [(e["scenario"], e["controller"]) for e in agg["results"]] == [("short-step", c) for c in CONTROLLERS]
    for e in agg["results"]:
        runs = serial.runs[(e["scenario"], e["controller"])]
        m = e["metrics"]["max_abs_error_mm"]
        vals = sorted(r["max_abs_error_mm"] for r in runs)
        assert m["max"] == vals[-1] and m["p50"] == vals[7] and m["p95"] == vals[15]
        assert m["nominal"] == serial.nominal[(e["scenario"], e["controller"])]["max_abs_error_mm"]
        for cnt in COUNTS:
            # a key the summaries lack is "not available", never 0
            if any(cnt.key in r for r in runs):
                assert isinstance(e[cnt.name]["samples"], int)
            else:
                assert e[cnt.name] is None and cnt.key in e["not_available"]
        assert e["faults"]["samples"] == sum(r["fault"] is not None for r in runs)
        worst = e["worst"]
        bad = [r for r in runs if r["fault"] is not None or r.get("runaway") is not None]
        if not bad:
            assert worst["value"] == vals[-1]
        assert worst["factors"] == dict(serial.variants["short-step"][worst["sample"]].factors)
    assert "n/a" in text_table(agg) or all(cnt.key in serial.runs[("short-step", "pid")][0] for cnt in COUNTS)


def test_figures_below_one_count_are_not_shown_as_measured():
    assert fmt(0.00005, True, 0.01) == "< 1 count"
    assert fmt(0.00005, False, 0.01) == "5e-05"
    assert fmt(0.25, True, 0.01) == "0.25"
    assert fmt(None, True, 0.01) == "-"
    # percentiles are sample values; an undefined metric ranks above every value
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.0
    assert percentile(list(range(1, 201)), 95) == 190
    assert percentile([1.0, 2.0, math.inf], 95) == math.inf


def test_report_and_figures_are_written(tmp_path, short_step):
    out = tmp_path / "campaign"
    p = run_cli("robustness", "--scenario", str(short_step), "--controller", "pid", "--controller",
                "smc-sob", "--samples", "4", "--workers", "1", "--out", str(out), timeout=600.0)
    assert p.returncode == 0, p.stderr
    assert "samples of the uncertainty set" in p.stdout
    report = (out / "report.md").read_text()
    assert "| rated_flow_l_min | 0.6 .. 1.4 x nominal |" in report and "## Worst samples" in report
    assert (out / "campaign.json").stat().st_size > 0
    rows = (out / "samples.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 4
    figs = sorted(x.name for x in out.glob("*.png"))
    assert "short-step-distribution.png" in figs and "short-step-max_abs_error_mm-vs-parameters.png" in figs
    assert all((out / f).stat().st_size > 10_000 for f in figs)
    for f in figs:
        assert f"]({f})" in report


def test_written_variant_is_the_same_rig(tmp_path, serial, short_step):
    cfg = shipped_config()
    sc = load_scenario(str(short_step))
    v = select_variant(cfg, sc, "5", SAMPLES, SEED)
    written = write_variant(cfg, [sc], v, tmp_path / "rig5.yaml")
    loaded = load_config(written[0])
    want_cfg, want_sc = apply_variant(cfg, sc, v)
    assert loaded.model == cfg.model                 # the controllers' model stays nominal
    assert loaded.encoder == want_cfg.encoder
    for name in type(cfg.plant).__slots__:
        a, b = getattr(loaded.plant, name), getattr(want_cfg.plant, name)
        assert a == pytest.approx(b, rel=1e-12, abs=0.0), name
    sc_file = load_scenario(str(written[1]))
    for f in ("constant_n", "sine_amplitude_n", "turbulence_rms_n", "step_n"):
        assert getattr(sc_file.disturbance, f) == pytest.approx(getattr(want_sc.disturbance, f), rel=1e-12)
    p = run_cli("hil", "--config", str(written[0]), "--scenario", str(written[1]), "--controller", "pid", "--json")
    assert p.returncode == 0, p.stderr
    import json

    got = json.loads(p.stdout)
    want = serial.runs[("short-step", "pid")][5]
    # the same rig to rounding of the parameters: the same figures to well under one count
    assert got["max_abs_error_mm"] == pytest.approx(want["max_abs_error_mm"], abs=1e-3)
    assert got["iae_mm_s"] == pytest.approx(want["iae_mm_s"], rel=1e-3)


@pytest.mark.parametrize("args, needle", [
    (["--samples", "0"], "--samples"),
    (["--samples", "many"], "--samples"),
    (["--workers", "0"], "--workers"),
    (["--seed", "-1"], "--seed"),
    (["--variant", "16", "--samples", "16"], "--variant"),
    (["--variant", "worst"], "--variant"),
    (["--write-variant", "-1", "x.yaml", "--samples", "4"], "--variant"),
    (["--scenario", "no-such-scenario"], "unknown scenario"),
    (["--controller", "lqr"], "--controller"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, needle):
    p = run_cli("robustness", *args)
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert any(needle in x for x in lines) and "Traceback" not in p.stderr, p.stderr
    assert p.stdout == ""


def test_unreachable_scheduler_gives_one_line_exit_3():
    pytest.importorskip("distributed")
    # port 9 (discard) on loopback: nothing listens, the connection is refused
    p = run_cli("robustness", "--samples", "2", "--dask", "tcp://127.0.0.1:9", "--dask-timeout-s", "2")
    assert p.returncode == 3, (p.returncode, p.stderr)
    lines = [x for x in p.stderr.splitlines() if x.strip() and not x.startswith("runs ")]
    assert len(lines) == 1 and "Dask scheduler" in lines[0], p.stderr


def test_unreachable_scheduler_fails_after_the_connect_timeout():
    """The wait is the given connect timeout (1 s), not distributed's 30 s default. Run as the
    user runs it (and so in a process of its own: a Dask client leaves threads behind, see
    tests/dask_campaign.py); the bound of 20 s leaves room for the interpreter's start-up and
    imports on a loaded machine and is still below the default alone."""
    pytest.importorskip("distributed")
    start = time.perf_counter()
    p = run_cli("robustness", "--samples", "2", "--scenario", "step", "--controller", "pid",
                "--dask", "tcp://127.0.0.1:9", "--dask-timeout-s", "1")
    elapsed = time.perf_counter() - start
    assert p.returncode == 3 and "cannot reach the Dask scheduler" in p.stderr, p.stderr
    assert elapsed < 20.0, elapsed


def test_config_without_an_uncertainty_set_is_refused(tmp_path):
    import yaml

    from rtctl.core.schema import load_yaml

    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    del data["uncertainty"]
    cfg = tmp_path / "bare.yaml"
    cfg.write_text(yaml.safe_dump(data))
    p = run_cli("robustness", "--config", str(cfg), "--samples", "2")
    assert p.returncode == 2 and "uncertainty" in p.stderr, p.stderr


def test_headline_table_for_the_readme(serial):
    import copy

    from rtctl.studies.robustness_report import headline_table

    agg = copy.deepcopy(aggregate(serial))
    for e in agg["results"]:
        e["scenario"] = "step"          # the small campaign's step stands in for the shipped one
    rows = headline_table(agg).splitlines()
    pid = [r for r in rows if "| step | max error (mm) | PID |" in r]
    assert len(pid) == 1
    want = fmt(aggregate(serial)["results"][0]["metrics"]["max_abs_error_mm"]["p95"], True, 0.01)
    assert f"| {want} |" in pid[0]
    # the steady-state error has the paper's figure beside it
    assert any("| steady-state error (mm) | PID |" in r and r.endswith("| 1.28 |") for r in rows)
