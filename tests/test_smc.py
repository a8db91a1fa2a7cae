"""SMC S-Ob / S/D-Ob: config, the control law, bumpless start, and the paper's experiments at 1 kHz."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from conftest import build_controller
from support.gains import parse_gains
from rtctl.config import load_config
from rtctl.controllers.smc import SmcSDOb, SmcSOb, make_smc
from rtctl.controllers.model import third_order_model
from rtctl.reference import RefSample
from rtctl.reference.scenario import load_scenario
from rtctl.core.schema import ConfigError
from rtctl.studies.tuning import run_case
from support.smc import make_params

CONFIG_PATH = Path(__file__).resolve().parent.parent / "configs" / "testbed.yaml"
DT = 1e-3
LIMIT = 0.02

SECTION = {
    "surface": "hydraulic", "c3_1_s": 100.0, "beta_m_s3": 3000.0, "switching": "sat",
    "boundary_layer_m_s2": 60.0,
    "observer": {"variant": "levant", "lipschitz_m_s3": 3e4, "disturbance_bound_m_s3": 1e4,
                 "substeps": 4, "model_valve_lag": True},
    "dob": {"bandwidth_rad_s": 30.0},
}


def _section(name="smc-sdob", **changes):
    s = {k: (dict(v) if isinstance(v, dict) else v) for k, v in SECTION.items()}
    if name == "smc-sob":
        del s["dob"]
    for k, v in changes.items():
        if v is None:
            s.pop(k, None)
        else:
            s[k] = v
    return s


# --- configuration --------------------------------------------------------------------------

def test_parse_builds_both_controllers_from_plain_mappings():
    p = make_params()
    sd = make_smc("smc-sdob", p, parse_gains("smc-sdob", _section()), DT, LIMIT)
    so = make_smc("smc-sob", p, parse_gains("smc-sob", _section("smc-sob")), DT, LIMIT)
    assert isinstance(sd, SmcSDOb) and sd.name == "smc-sdob"
    assert isinstance(so, SmcSOb) and not isinstance(so, SmcSDOb) and so.name == "smc-sob"
    assert so.obs.dob is None and sd.obs.dob is not None and sd.obs.dob.kd == 30.0
    m = third_order_model(p)
    assert (sd.c1, sd.c2, sd.c3) == (m.a2, m.a3, 100.0)     # surface: hydraulic
    ex = make_smc("smc-sdob", p, parse_gains("smc-sdob", _section(surface="explicit", c1_1_s2=1e4, c2_1_s=200.0)),
                  DT, LIMIT)
    assert (ex.c1, ex.c2) == (1e4, 200.0)
    assert len(sd.terms()) == len(sd.term_names)


@pytest.mark.parametrize("name, changes, word", [
    ("smc-sdob", {"c1_1_s2": 1e4}, "surface: hydraulic"),
    ("smc-sdob", {"surface": "explicit", "c1_1_s2": 1e4}, "c2_1_s"),
    ("smc-sdob", {"switching": "tanh"}, "switching"),
    ("smc-sdob", {"dob": None}, "dob"),
    ("smc-sdob", {"gain": 1.0}, "unknown key"),
    ("smc-sob", {"dob": {"bandwidth_rad_s": 30.0}}, "unknown key"),
    ("smc-sdob", {"c3_1_s": 0.0}, "c3_1_s"),
    ("smc-sdob", {"observer": {"lipschitz_m_s3": -1.0}}, "lipschitz_m_s3"),
])
def test_parse_rejects_mistakes_naming_the_key(name, changes, word):
    with pytest.raises(ConfigError, match=word):
        parse_gains(name, _section(name, **changes))


def test_make_smc_checks_name_against_the_section():
    parsed = parse_gains("smc-sdob", _section())
    with pytest.raises(ValueError, match="dob"):
        make_smc("smc-sob", make_params(), parsed, DT, LIMIT)
    with pytest.raises(ValueError, match="unknown"):
        make_smc("smc-x", make_params(), parsed, DT, LIMIT)


def test_violated_observer_gains_warn_at_construction():
    paper = {"variant": "paper", "mu1": 13.6, "mu2": 3.11e4, "mu3": 1.1e5,
             "disturbance_bound_m_s3": 3e4, "substeps": 4, "model_valve_lag": True}
    with pytest.warns(UserWarning, match="Eq. 22"):
        make_smc("smc-sdob", make_params(), parse_gains("smc-sdob", _section(observer=paper)), DT, LIMIT)


# --- the control law ------------------------------------------------------------------------

def _stepped(switching, beta=3000.0):
    """An smc-sdob (explicit surface, so every term counts) after one update off the reference."""
    sec = _section(surface="explicit", c1_1_s2=2e6, c2_1_s=500.0, switching=switching,
                   beta_m_s3=beta)
    ctl = make_smc("smc-sdob", make_params(), parse_gains("smc-sdob", sec), DT, 1.0)
    ref = RefSample(0.030, 0.02, 0.5, 3.0)
    ctl.reset(ref, 0.0300, 0.0)
    u = ctl.update(RefSample(0.0301, 0.02, 0.5, 3.0), 0.03002, 1e-3, DT)
    return ctl, RefSample(0.0301, 0.02, 0.5, 3.0), u


def _rest(ctl, ref):
    """k_u u minus the reaching term: x3d' + c2 e3 + c1 e2 + f(x^) - d^ (docs/model.md 3.2), plus the
    start-up offset."""
    s, x1, x2, x3, d_hat, _, u_off = ctl.terms()
    m = ctl.model
    e1, e2, e3 = ref.x_m - x1, ref.v_m_s - x2, ref.a_m_s2 - x3
    assert s == pytest.approx(e3 + ctl.c2 * e2 + ctl.c1 * e1, rel=1e-12)
    law = ref.j_m_s3 + ctl.c2 * e3 + ctl.c1 * e2 + m.a1 * x1 + m.a2 * x2 + m.a3 * x3 - d_hat
    return law + u_off * m.k_u, s


@pytest.mark.parametrize("switching", ["sign", "sat"])
def test_control_law_is_model_md_3_2(switching):
    ctl, ref, u = _stepped(switching)
    rest, s = _rest(ctl, ref)
    beta, phi = ctl.beta, ctl.cfg.boundary_layer_m_s2
    sw = math.copysign(1.0, s) if switching == "sign" else max(-1.0, min(1.0, s / phi))
    assert u == pytest.approx((ctl.c3 * s + rest + beta * sw) / ctl.model.k_u, rel=1e-9)
    assert ctl.terms()[5] == pytest.approx(beta * sw / ctl.model.k_u, rel=1e-12)
    assert abs(s) > 0.0


@pytest.mark.parametrize("beta", [1e6, 3000.0], ids=["inside", "outside"])
def test_implicit_switching_solves_the_backward_euler_reaching_law(beta):
    """s+ = s - h (c3 s+ + beta sigma), sigma in Sgn(s+): inside (s+ = 0) and outside |s| <= h beta."""
    ctl, ref, u = _stepped("implicit", beta)
    rest, s = _rest(ctl, ref)
    reach = u * ctl.model.k_u - rest
    h, beta, c3 = DT, ctl.beta, ctl.c3
    sigma = ctl.terms()[5] * ctl.model.k_u / beta
    s_next = s - h * reach
    assert abs(sigma) <= 1.0 + 1e-12
    assert s_next == pytest.approx(s - h * (c3 * s_next + beta * sigma), rel=1e-9, abs=1e-9)
    if abs(s) <= h * beta:
        assert s_next == pytest.approx(0.0, abs=1e-9 * abs(s))
    else:
        assert sigma == pytest.approx(math.copysign(1.0, s), rel=1e-12) and s_next * s > 0.0
    assert (abs(s) <= h * beta) == (beta > 1e5)            # the two cases are both exercised


@pytest.mark.parametrize("name", ["smc-sob", "smc-sdob"])
def test_reset_is_bumpless(name):
    """Taking over a plant in steady motion (u_a = 2 mA, v = k_u u_a / a2) or holding against a
    load (u_a = 0.1 mA at rest): the first output is the current already applied."""
    ctl = make_smc(name, make_params(), parse_gains(name, _section(name)), DT, LIMIT)
    u_a = 2e-3
    v = u_a * ctl.model.velocity_gain_m_s_per_a
    ctl.reset(RefSample(0.04, v, 0.0, 0.0), 0.04, u_a)
    u = ctl.update(RefSample(0.04 + v * DT, v, 0.0, 0.0), 0.04 + v * DT, u_a, DT)
    # within 0.25 % of rated current: the observer's own chattering floor moves s by ~10 m/s^2
    assert u == pytest.approx(u_a, abs=5e-5)
    hold = RefSample(0.04, 0.0, 0.0, 0.0)
    ctl.reset(hold, 0.04, 1e-4)
    assert ctl.update(hold, 0.04, 1e-4, DT) == pytest.approx(1e-4, abs=5e-5)


def test_smc_sob_start_offset_decays():
    ctl = make_smc("smc-sob", make_params(), parse_gains("smc-sob", _section("smc-sob")), DT, LIMIT)
    hold = RefSample(0.04, 0.0, 0.0, 0.0)
    ctl.reset(hold, 0.04, 1e-4)
    first = None
    for _ in range(200):                               # 10 time constants of 20 ms
        ctl.update(hold, 0.04, 1e-4, DT)
        first = ctl.u_off if first is None else first
    assert first == pytest.approx(1e-4, rel=0.3)
    assert abs(ctl.u_off) < 1e-4 * math.exp(-9.0)


def test_smc_sdob_seeds_the_dob_only_within_the_observer_margin():
    ctl = make_smc("smc-sdob", make_params(), parse_gains("smc-sdob", _section()), DT, LIMIT)
    ref = RefSample(0.0, 0.0, 0.0, 0.0)                # at x = 0 the law without d^ gives 0 A
    ctl.reset(ref, 0.0, 2e-4)                          # small: all of it goes to d^
    assert ctl.obs.d_hat == pytest.approx(-2e-4 * ctl.model.k_u, rel=1e-9)
    assert ctl.update(ref, 0.0, 2e-4, DT) == pytest.approx(2e-4, abs=1e-5) and ctl.u_off == 0.0
    ctl.reset(ref, 0.0, 5e-3)                          # large: d^ at the margin, the rest decays
    margin = ctl.cfg.observer.mu3 - ctl.cfg.observer.disturbance_bound_m_s3
    assert ctl.obs.d_hat == pytest.approx(-margin)
    ctl.update(ref, 0.0, 5e-3, DT)
    assert ctl.u_off == pytest.approx(5e-3 - margin / ctl.model.k_u, rel=1e-9)


# --- the paper's experiments, at 1 kHz on the documented plant -------------------------------

@pytest.fixture(scope="module")
def config():
    cfg = load_config(CONFIG_PATH)
    missing = [n for n in ("smc-sob", "smc-sdob") if n not in cfg.controllers]
    if missing:
        pytest.fail(f"{CONFIG_PATH.name}: controllers {missing} missing (the SMC gain sections)")
    return cfg


@pytest.fixture(scope="module")
def runs(config):
    out = {}
    rate = config.loop.rate_hz
    assert rate == 1000.0
    for sc in ("step", "tracking"):
        scenario = load_scenario(sc, config.plant.stroke_m)
        for name in ("pid", "smc-sob", "smc-sdob"):
            ctl = build_controller(name, config, 1.0 / rate)
            out[name, sc] = run_case(ctl, config.plant, config.encoder, scenario, rate,
                                     config.limits.current_limit_a)
    return out


def test_no_instability_nan_or_end_stop(runs):
    for (name, sc), r in runs.items():
        assert r.fault is None, (name, sc, r.fault)
        assert r.end_stop_hits == 0, (name, sc)
        assert all(v is None or math.isfinite(v) for v in r.metrics.values()), (name, sc)


def test_smc_sdob_meets_the_targets(runs):
    step = runs["smc-sdob", "step"].metrics
    track = runs["smc-sdob", "tracking"].metrics
    assert step["rise_time_s"] is not None and step["rise_time_s"] <= 0.6
    assert step["steady_state_error_mm"] <= 0.02
    assert track["max_abs_error_mm"] <= 1.0


def test_smc_sdob_beats_the_pid_and_the_dob_pays(runs):
    sd, so, pid = (runs[n, "step"].metrics for n in ("smc-sdob", "smc-sob", "pid"))
    assert pid["rise_time_s"] is None or sd["rise_time_s"] < pid["rise_time_s"]
    assert sd["steady_state_error_mm"] < pid["steady_state_error_mm"]
    assert runs["smc-sdob", "tracking"].metrics["max_abs_error_mm"] < \
        runs["pid", "tracking"].metrics["max_abs_error_mm"]
    assert sd["steady_state_error_mm"] < so["steady_state_error_mm"]


def test_every_switching_term_is_stable_and_sat_chatters_least(config):
    """The chattering index sum |du| of the paper's sign, the boundary layer and the implicit
    reaching law, on the step (smc-sdob gains otherwise as configured)."""
    scenario = load_scenario("step", config.plant.stroke_m)
    base = config.controllers["smc-sdob"]
    du = {}
    for sw in ("sign", "sat", "implicit"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            ctl = SmcSDOb(config.model, replace(base, switching=sw), DT, LIMIT)
        r = run_case(ctl, config.plant, config.encoder, scenario, 1000.0, LIMIT)
        assert r.fault is None and r.end_stop_hits == 0, sw
        assert r.metrics["rise_time_s"] is not None and r.metrics["rise_time_s"] <= 0.6, sw
        assert r.metrics["steady_state_error_mm"] <= 0.02, sw
        du[sw] = r.metrics["sum_abs_du_ma"]
    assert du["sat"] < du["sign"] and du["sat"] < du["implicit"]


def test_bench_reports_every_controller(config):
    from benchmarks.controllers import bench_controllers

    out = bench_controllers(repeats=300, config_path=CONFIG_PATH)
    for key in ("pid", "smc_sob", "smc_sdob", "simple_pid"):
        assert out[f"{key}_median_us"] > 0.0 and math.isfinite(out[f"{key}_median_us"])


# --- one law, compiled or not ----------------------------------------------------------------

def test_compiled_kernels_match_the_interpreted_ones_bit_for_bit(tmp_path):
    """The same closed-loop trace (every controller, switching function and observer variant,
    resets and period jitter) from the compiled kernels here and from the same functions run
    as Python (RTCTL_JIT=0) in a subprocess: identical to the last bit."""
    import os
    import subprocess
    import sys

    import numpy as np

    from rtctl.core.jit import JIT_ENABLED
    from support.smc import kernel_trace

    if not JIT_ENABLED:
        pytest.skip("the kernels are not compiled in this process (RTCTL_JIT=0 or no numba)")
    out = tmp_path / "interpreted.npy"
    tests = Path(__file__).resolve().parent
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import numpy as np; "
            "from rtctl.core.jit import JIT_ENABLED; assert not JIT_ENABLED; "
            "from support.smc import kernel_trace; "
            "np.save(sys.argv[3], np.array(kernel_trace(sys.argv[2]), dtype=np.float64))")
    env = {**os.environ, "RTCTL_JIT": "0"}
    proc = subprocess.run([sys.executable, "-c", code, str(tests), str(CONFIG_PATH), str(out)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    interpreted = np.load(out)
    compiled = np.array(kernel_trace(str(CONFIG_PATH)), dtype=np.float64)
    assert compiled.shape == interpreted.shape
    assert np.all(np.isfinite(compiled[:, 0]))
    differ = compiled.view(np.uint64) != interpreted.view(np.uint64)
    assert not differ.any(), f"{differ.sum()} values differ, first at {np.argwhere(differ)[0]}"
