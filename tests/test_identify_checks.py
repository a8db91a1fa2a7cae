"""`rtctl identify` refuses or flags what it cannot fit: a log taken with the water-flow
disturbance (refused before the fit when the log records the force, a simulated run's; after
the fit when it cannot, a rig's: the issue's 7.0 +- 9 ms spool lag and -0.9 period delay),
and a narrowed set wider than the prior (the base range kept). The README's validation
advice, the flow-off `validate` scenario, gives the fit it claims (>= 99.4 %)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from conftest import run_cli, shipped_config, write_recorder_csv
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """identify, validate and tracking under PID as `rtctl hil --log` writes them; and the
    tracking log as a rig's log has it (no force measured: NaN)."""
    tmp = tmp_path_factory.mktemp("idchecks")
    cfg = shipped_config()
    out = {}
    for name in ("identify", "validate", "tracking"):
        run = run_hil(cfg, load_scenario(name, cfg.plant.stroke_m), "pid")
        assert run.result.fault is None
        out[name] = tmp / f"{name}.csv"
        write_recorder_csv(out[name], run.recorder.columns, run.recorder.rows())
        if name == "tracking":
            cols = list(run.recorder.columns)
            rows = run.recorder.rows().copy()
            rows[:, cols.index("force_n")] = math.nan
            out["rig"] = tmp / "tracking-rig.csv"
            write_recorder_csv(out["rig"], cols, rows)
    out["dir"] = tmp
    return out


def test_a_log_with_the_disturbance_is_refused_before_the_fit(logs):
    t0 = time.perf_counter()
    proc = run_cli("identify", str(logs["tracking"]), "--model-out", str(logs["dir"] / "m.yaml"))
    assert proc.returncode == 2 and "logged with a disturbance force up to" in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and not (logs["dir"] / "m.yaml").exists()
    assert time.perf_counter() - t0 < 10.0          # no fit ran (a fit takes 4-20 s)
    proc = run_cli("identify", str(logs["identify"]), "--validate", str(logs["tracking"]))
    assert proc.returncode == 2 and "tracking.csv: logged with a disturbance" in proc.stderr


def test_a_rigs_disturbed_log_is_fitted_then_refused_naming_what_it_cannot_tell(logs):
    out = logs["dir"] / "rig-id.yaml"
    proc = run_cli("identify", str(logs["rig"]), "--model-out", str(out), timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "not written: spool_time_constant_ms" in proc.stderr and "as large as the value" in proc.stderr
    assert not out.exists()


def test_the_refusals_and_the_flags_on_the_fit_itself(logs):
    from rtctl.studies.identification.checks import refusals, wider_than_prior
    from rtctl.studies.identification.fit import DELAY_KEY, held_spread, identify
    from rtctl.studies.identification.log import read_log

    cfg = shipped_config()
    log = read_log(logs["rig"], cfg.loop.period_s)
    fit = identify(log, cfg.model, resolution_m=cfg.encoder.resolution_m,
                   spread=held_spread(cfg.model, cfg.uncertainty))
    why = refusals(fit)
    assert any(w.startswith("spool_time_constant_ms") for w in why)
    if fit.values[DELAY_KEY] < -0.5:
        assert any(w.startswith(DELAY_KEY) and "not causal" in w for w in why)
    assert DELAY_KEY in wider_than_prior(fit, cfg.uncertainty, 3.0)   # was written as delay_samples: [0, 26]


def test_the_validate_scenario_gives_the_fit_the_readme_claims_and_flags_what_stays_wide(logs):
    import yaml

    out = logs["dir"] / "good.yaml"
    proc = run_cli("identify", str(logs["identify"]), "--validate", str(logs["validate"]), "--model-out", str(out),
                   "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["validation"]["fit_percent"] >= 99.4 and res["refused"] == []
    data = yaml.safe_load(out.read_text())
    assert res["not_narrowed"], "the friction and leakage +-3 se are wider than the set on this log"
    for key in res["not_narrowed"]:
        assert key not in data["uncertainty"]          # the base range stays (merged from the base)
        assert f"# {key}: +-3 se" in out.read_text()
    check = run_cli("check-config", str(out))
    assert check.returncode == 0, check.stderr
    assert np.isfinite(res["parameters"]["rated_flow_l_min"]["value"])
