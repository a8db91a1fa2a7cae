"""The controllers compensate the model's valve null bias: the command is the law's current
minus the bias, so a bias that has been identified costs no integral action or DOB effort."""

from __future__ import annotations

import dataclasses

import pytest

from support.gains import parse_gains
from rtctl.config import load_config
from rtctl.controllers.pid import PID
from rtctl.controllers.smc import make_smc
from rtctl.reference import RefSample
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil
from support.smc import make_params
from test_smc import CONFIG_PATH, DT, LIMIT, _section

BIAS_A = 0.4e-3   # +2 % of rated, the data-sheet limit


def test_pid_subtracts_the_bias_and_its_reset_stays_bumpless():
    pid = PID(2.0, 0.5, 0.1, 0.0, 0.075, 0.02, 0.02, null_bias_a=BIAS_A)
    hold = RefSample(0.04, 0.0, 0.0, 0.0)
    pid.reset(hold, 0.04, -BIAS_A)          # the current that centres the biased spool
    assert pid.update(hold, 0.04, -BIAS_A, DT) == pytest.approx(-BIAS_A, abs=1e-12)
    assert pid.terms()[1] == pytest.approx(0.0, abs=1e-12)   # no integral needed for it
    pid.reset(hold, 0.04, 3e-3)
    assert pid.update(hold, 0.04, 3e-3, DT) == pytest.approx(3e-3, abs=1e-12)


def test_pid_rejects_a_bias_outside_the_current_limit():
    with pytest.raises(ValueError, match="null_bias_a"):
        PID(2.0, 0.5, 0.1, 0.0, 0.075, 0.02, 0.02, null_bias_a=0.03)


@pytest.mark.parametrize("name", ["smc-sob", "smc-sdob"])
def test_smc_law_works_on_the_current_the_valve_sees(name):
    """Fed the same measurements, an SMC whose model has the bias commands exactly the bias
    less than one without it, when each is given its own last command."""
    plain = make_smc(name, make_params(), parse_gains(name, _section(name)), DT, LIMIT)
    biased = make_smc(name, make_params(valve_null_bias_a=BIAS_A), parse_gains(name, _section(name)), DT, LIMIT)
    ref = RefSample(0.04, 0.0, 0.0, 0.0)
    plain.reset(ref, 0.04, 1e-3)
    biased.reset(ref, 0.04, 1e-3 - BIAS_A)
    u_p, u_b = 1e-3, 1e-3 - BIAS_A
    for k in range(50):
        r = RefSample(0.04 + 1e-5 * k, 1e-2, 0.0, 0.0)
        y = 0.04 + 0.9e-5 * k
        u_p, u_b = plain.update(r, y, u_p, DT), biased.update(r, y, u_b, DT)
        assert u_b == pytest.approx(u_p - BIAS_A, abs=1e-9)


@pytest.mark.parametrize("name", ["pid", "smc-sdob"])
def test_a_known_bias_needs_no_integral_action(name):
    """On a plant with a 0.4 mA bias held at mid-stroke, the PID's integral (the S/D-Ob's d^)
    carries the bias when the model does not know it and not when it does: the two runs'
    final integral terms differ by the bias (as a fraction of rated; times k_u for d^)."""
    cfg = load_config(CONFIG_PATH)
    plant = dataclasses.replace(cfg.plant, valve_null_bias_a=BIAS_A)
    sc = load_scenario("disturbance-step", cfg.plant.stroke_m)
    sc = dataclasses.replace(sc, disturbance=dataclasses.replace(sc.disturbance, constant_n=0.0,
                                                                 step_n=0.0))
    term = {"pid": "pid_i", "smc-sdob": "d_hat_m_s3"}[name]
    out = {}
    for known in (False, True):
        model = dataclasses.replace(cfg.model, valve_null_bias_a=BIAS_A if known else 0.0)
        run = run_hil(dataclasses.replace(cfg, plant=plant, model=model), sc, name)
        out[known] = float(run.recorder.column(term)[-1])
        assert run.result.fault is None
    if name == "pid":
        expected = BIAS_A / cfg.model.rated_current_a
    else:
        from rtctl.controllers.model import third_order_model
        expected = -third_order_model(cfg.model).k_u * BIAS_A
    assert out[True] - out[False] == pytest.approx(expected, rel=0.15)
