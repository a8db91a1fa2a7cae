"""The shipped SMC gains over the uncertainty set: the observer's gains scheduled on the current
(observers.py, `input_gain_error`) keep it on its sliding mode when the valve's flow gain differs
from the model's; `rtctl tune-robust` (rtctl.studies.tuning_robust) judges a candidate on many rigs."""

from __future__ import annotations

import dataclasses
import math
import os
import warnings

import pytest

from support.gains import parse_observer
from rtctl.config import load_config
from rtctl.controllers.model import third_order_model
from rtctl.controllers.observer_gains import LEVANT_COEFFS, ObserverGains
from rtctl.controllers.observers import SlidingModeObserver
from rtctl.reference.scenario import load_scenario
from rtctl.core.schema import ConfigError
from rtctl.studies.tuning_robust import (Candidate, evaluate_candidate, objective, read_log, run_figures,
                                 summarise)
from support.smc import make_params
from test_smc import CONFIG_PATH


def test_scheduled_gains_follow_the_current_and_release_slowly():
    model = third_order_model(make_params())
    g = ObserverGains.levant(3e4, substeps=4, disturbance_bound_m_s3=1e4, input_gain_error=0.45,
                             gain_hold_s=0.1)
    obs = SlidingModeObserver(model, g)
    obs.reset(0.04)
    assert (obs.mu1, obs.mu2, obs.mu3) == pytest.approx((g.mu1, g.mu2, g.mu3), rel=1e-12)
    obs.step(0.04, 0.02, 1e-3)                        # full current for one period
    lip = 3e4 + 0.45 * model.k_u * 0.02 / LEVANT_COEFFS[2]
    assert obs.mu3 == pytest.approx(LEVANT_COEFFS[2] * lip, rel=1e-12)
    assert obs.mu1 == pytest.approx(LEVANT_COEFFS[0] * lip ** (1 / 3), rel=1e-12)
    for _ in range(100):                               # 0.1 s at no current: one hold time
        obs.step(0.04, 0.0, 1e-3)
    assert obs.lip == pytest.approx(3e4 + (lip - 3e4) * math.exp(-1.0), rel=1e-9)
    plain = SlidingModeObserver(model, ObserverGains.levant(3e4, substeps=4))
    plain.step(0.04, 0.02, 1e-3)
    assert plain.mu3 == pytest.approx(LEVANT_COEFFS[2] * 3e4)   # no schedule: fixed gains


@pytest.mark.parametrize("section", [
    {"variant": "paper", "mu1": 1.0, "mu2": 1.0, "mu3": 1.0, "disturbance_bound_m_s3": 0.5,
     "input_gain_error": 0.4},
    {"lipschitz_m_s3": 3e4, "input_gain_error": -0.1},
    {"lipschitz_m_s3": 3e4, "input_gain_error": 0.4, "gain_hold_ms": 0.0},
])
def test_schedule_config_mistakes_are_one_line_errors(section):
    with pytest.raises((ConfigError, ValueError)):
        parse_observer(section)


@pytest.fixture(scope="module")
def config():
    return load_config(CONFIG_PATH)


@pytest.mark.parametrize("name", ["smc-sob", "smc-sdob"])
@pytest.mark.parametrize("flow, supply", [(0.6, 0.9), (1.4, 1.05)])
def test_shipped_smc_holds_a_raw_step_at_the_flow_gain_corners(config, name, flow, supply):
    """The issue's runaway: plant flow gain x0.8 / x1.2 sent x1^ to kilometres. At the set's
    corners (flow x0.6 with the supply sagging 10 %, x1.4 with it 5 % high) the unshaped step,
    which saturates the valve, settles to within a few counts and no soft limit is touched."""
    p = config.plant
    plant = dataclasses.replace(p, area_gradient_m=p.area_gradient_m * flow,
                                supply_pressure_pa=p.supply_pressure_pa * supply)
    sc = load_scenario("step-raw", p.stroke_m)
    f = run_figures(dataclasses.replace(config, plant=plant), sc, name, 0)
    assert not f.failed, f.cause
    assert f.final_rms_mm <= 0.05


def test_unscheduled_observer_runs_away_where_the_scheduled_one_holds(config):
    """The cause, isolated: the same smc-sdob without the schedule loses the reference at flow
    x1.4 (the observer's sliding mode breaks under rho k_u u > mu3)."""
    p = config.plant
    plant = dataclasses.replace(p, area_gradient_m=p.area_gradient_m * 1.4)
    g = config.controllers["smc-sdob"]
    fixed = dataclasses.replace(g, observer=dataclasses.replace(g.observer, input_gain_error=0.0))
    cfg = dataclasses.replace(config, plant=plant,
                              controllers=dataclasses.replace(config.controllers, smc_sdob=fixed))
    sc = load_scenario("step-raw", p.stroke_m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        f = run_figures(cfg, sc, "smc-sdob", 0)
    assert f.failed


def test_objective_counts_failures_over_a_small_campaign(tmp_path):
    """Four rigs of the default set: the shipped gains fail none; pinning the unscheduled L of
    the old tuning fails some, and the objective charges each failure FAIL_PENALTY."""
    log = tmp_path / "runs.jsonl"
    niceness = os.nice(0)
    shipped = evaluate_candidate(str(CONFIG_PATH), Candidate(), ["smc-sdob"], ["step-raw"],
                                 samples=4, seed=3, workers=1, log_path=str(log))
    # in process, the campaign leaves this process's priority alone (only pool workers lower
    # theirs): the real-time tests that follow in this session run at the priority it started with
    assert os.nice(0) == niceness
    assert read_log(str(log)) == shipped          # a campaign cut short can be summarised
    old = evaluate_candidate(str(CONFIG_PATH), Candidate(
        gains={"smc-sdob.observer.input_gain_error": 0.0}), ["smc-sdob"], ["step-raw"],
        samples=4, seed=3, workers=1)
    row = summarise(shipped)["smc-sdob"]["step-raw"]
    assert row["runs"] == 4 and row["failed"] == 0
    assert summarise(old)["smc-sdob"]["step-raw"]["failed"] >= 1
    assert objective(old) >= objective(shipped) + 100.0
