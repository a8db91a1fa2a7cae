"""Plant simulator (hil/plant/hydraulics.py) against docs/model.md section 1."""

from __future__ import annotations

import dataclasses
import math
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import shipped_config
from rtctl.core.jit import JIT_ENABLED
from rtctl.hil.plant.hydraulics import Plant

DT = 1e-3


P = shipped_config().plant
# The ideal valve and cylinder (no null bias, no seal friction): the properties of the valve law.
IDEAL = dataclasses.replace(P, valve_null_bias_a=0.0, coulomb_friction_n=0.0, static_friction_n=0.0)
# A rig as it may be: the shipped seal friction and a null bias of +1.5 % of rated.
REAL = dataclasses.replace(P, valve_null_bias_a=0.3e-3)


def run(plant: Plant, current_a: float, force_n: float, duration_s: float) -> list[tuple]:
    """Step at DT for duration_s; return the state after every step."""
    out = []
    for _ in range(round(duration_s / DT)):
        plant.step(current_a, force_n, DT)
        out.append(plant.state())
    return out


def test_derived_testbed_figures() -> None:
    assert P.max_speed_m_s == pytest.approx(0.158, rel=2e-3)
    assert P.hydraulic_natural_freq_rad_s == pytest.approx(2.8e3, rel=0.01)


# ------------------------------------------------------------- accuracy

def _profile_current(t: float) -> float:
    """A few current steps plus a 3 Hz sine; stays well inside the stroke from mid-stroke."""
    if t < 0.4:
        base = 2e-3
    elif t < 0.9:
        base = -3e-3
    elif t < 1.4:
        base = 1e-3
    else:
        base = -1e-3
    return base + 1.5e-3 * math.sin(2.0 * math.pi * 3.0 * t)


def _reference_rhs(t, y, i_a, f_n):
    """docs/model.md section 1, written independently of hil/plant/hydraulics.py (4 states, spool integrated)."""
    xv, pl, x, v = y
    a = REAL.supply_pressure_pa - (math.copysign(1.0, xv) * pl if xv != 0.0 else 0.0)
    q = REAL.discharge_coeff * REAL.area_gradient_m * xv * math.sqrt(max(a, 0.0) / REAL.density_kg_m3)
    i_sat = max(-REAL.rated_current_a, min(REAL.rated_current_a, i_a + REAL.valve_null_bias_a))
    # Seal friction: Stribeck level times a smooth sign, as configs/testbed.yaml describes it.
    level = REAL.coulomb_friction_n + (REAL.static_friction_n - REAL.coulomb_friction_n) * math.exp(
        -math.log1p((v / REAL.stribeck_velocity_m_s) ** 2))
    friction = level * math.tanh(math.asinh(v / REAL.friction_smoothing_m_s))
    return [
        (REAL.spool_gain_m_per_a * i_sat - xv) / REAL.spool_time_constant_s,
        4.0 * REAL.bulk_modulus_pa / REAL.total_volume_m3
        * (q - REAL.piston_area_m2 * v - REAL.leakage_m5_per_n_s * pl),
        v,
        (REAL.piston_area_m2 * pl - REAL.damping_n_s_per_m * v - REAL.spring_n_per_m * x - f_n - friction)
        / REAL.mass_kg,
    ]


def test_matches_stiff_reference_integrator() -> None:
    solve_ivp = pytest.importorskip("scipy.integrate").solve_ivp
    force = 50.0
    x0 = 0.5 * REAL.stroke_m
    plant = Plant(REAL, x0)
    y = [0.0, 0.0, x0, 0.0]
    err_x = err_p = err_xv = 0.0
    xs = []
    for k in range(2000):                      # 2 s, ZOH per period
        i_a = _profile_current(k * DT)
        sol = solve_ivp(_reference_rhs, (k * DT, (k + 1) * DT), y, method="LSODA",
                        rtol=1e-9, atol=[1e-13, 1e-3, 1e-13, 1e-11], args=(i_a, force))
        assert sol.success
        y = list(sol.y[:, -1])
        plant.step(i_a, force, DT)
        xv, pl, x, _ = plant.state()
        err_x = max(err_x, abs(x - y[2]))
        err_p = max(err_p, abs(pl - y[1]))
        err_xv = max(err_xv, abs(xv - y[0]))
        xs.append(x)
    assert plant.end_stop_hits == 0 and min(xs) > 0.01 and max(xs) < REAL.stroke_m - 0.01
    assert max(xs) - min(xs) > 0.01             # the profile does move the piston
    assert err_x < 1e-6
    assert err_p < 1e3                          # Pa, of ~3e5 Pa swings at 450 Hz
    assert err_xv < 1e-9


def test_coarse_single_step_rk4_is_not_good_enough() -> None:
    """Sanity of the accuracy test's premise: one RK4 step per 1 ms is visibly wrong."""
    fine = Plant(P, 0.03)
    coarse = Plant(P, 0.03, substep_s=DT)
    worst = 0.0
    for k in range(300):
        i_a = _profile_current(k * DT)
        fine.step(i_a, 50.0, DT)
        coarse.step(i_a, 50.0, DT)
        worst = max(worst, abs(fine.state()[1] - coarse.state()[1]))
    assert fine.substeps_per_step >= 10
    assert worst > 1e4


# ------------------------------------------------------------- end stops

@pytest.mark.parametrize("upper", [True, False])
def test_end_stop_clamps_holds_and_releases(upper: bool) -> None:
    sign = 1.0 if upper else -1.0
    stop_x = P.stroke_m if upper else 0.0
    plant = Plant(P, 0.065 if upper else 0.010)
    i_in = sign * P.rated_current_a
    arrived_at = None
    for k in range(500):                           # 0.5 s into the stop at rated current
        plant.step(i_in, 0.0, DT)
        assert 0.0 <= plant.x_m <= P.stroke_m      # never penetrates
        assert abs(plant.state()[1]) <= P.supply_pressure_pa
        if plant.at_end_stop and arrived_at is None:
            arrived_at = k
        if arrived_at is not None:                  # held while the force pushes into the stop
            assert plant.x_m == stop_x
            assert plant.v_m_s == 0.0
            assert plant.at_end_stop
    assert arrived_at is not None and arrived_at < 150   # 10 mm at <= 0.158 m/s
    assert plant.end_stop_hits == 1
    # Valve open into a blocked piston: the load pressure goes to supply.
    assert sign * plant.state()[1] > 0.95 * P.supply_pressure_pa
    left_at = None
    for k in range(100):                            # reverse the current
        plant.step(-i_in, 0.0, DT)
        assert 0.0 <= plant.x_m <= P.stroke_m
        if not plant.at_end_stop:
            left_at = k
            break
    assert left_at is not None and left_at < 20
    run(plant, -i_in, 0.0, 0.02)
    assert sign * (stop_x - plant.x_m) > 1e-3
    assert -sign * plant.v_m_s > 0.05
    assert plant.end_stop_hits == 1


def test_force_into_stop_holds_without_new_hits() -> None:
    plant = Plant(IDEAL, 0.0)
    assert plant.at_end_stop and plant.end_stop_hits == 0
    run(plant, 0.0, 200.0, 0.3)                     # F_d > 0 pushes towards x = 0
    assert plant.x_m == 0.0 and plant.v_m_s == 0.0 and plant.end_stop_hits == 0
    run(plant, 0.2 * P.rated_current_a, 200.0, 0.1)  # valve opens: leaves the stop
    assert plant.x_m > 1e-3 and not plant.at_end_stop


def test_pumping_load_keeps_pressure_within_supply() -> None:
    """A force larger than Ap*Ps against an open valve: P_L saturates at Ps, x is pushed back."""
    plant = Plant(P, 0.04)
    f_big = 2.0 * P.piston_area_m2 * P.supply_pressure_pa
    states = run(plant, P.rated_current_a, f_big, 0.1)
    assert all(abs(s[1]) <= P.supply_pressure_pa for s in states)
    assert max(s[1] for s in states) == P.supply_pressure_pa
    assert plant.x_m < 0.04


def test_hit_counter_counts_each_arrival_and_reset_clears_it() -> None:
    plant = Plant(P, 0.070)
    for _ in range(3):
        run(plant, P.rated_current_a, 0.0, 0.1)
        run(plant, -P.rated_current_a, 0.0, 0.05)
    assert plant.end_stop_hits == 3
    plant.reset(0.03)
    assert plant.end_stop_hits == 0 and not plant.at_end_stop
    assert plant.state() == (0.0, 0.0, 0.03, 0.0)


# ------------------------------------------------------------- valve

def test_no_load_speed_is_rated_flow_over_area() -> None:
    """b = k = Ctl = 0 and F_d = 0: P_L settles to ~0 and v = Q_rated / Ap exactly."""
    free = dataclasses.replace(IDEAL, damping_n_s_per_m=0.0, spring_n_per_m=0.0,
                               leakage_m5_per_n_s=0.0)
    for sign in (1.0, -1.0):
        plant = Plant(free, 0.0375 - sign * 0.030)
        run(plant, sign * P.rated_current_a, 0.0, 0.1)
        assert not plant.at_end_stop
        assert plant.v_m_s == pytest.approx(sign * 6.70e-3 / 60.0 / 7.07e-4, rel=2e-3)
        assert abs(plant.state()[1]) < 2e-3 * P.supply_pressure_pa
    half = Plant(free, 0.01)
    run(half, 0.5 * P.rated_current_a, 0.0, 0.1)
    assert half.v_m_s == pytest.approx(0.5 * free.max_speed_m_s, rel=2e-3)


def test_testbed_speed_at_rated_current_close_to_no_load_speed() -> None:
    plant = Plant(P, 0.005)
    run(plant, P.rated_current_a, 0.0, 0.1)
    assert 0.97 * 0.158 < plant.v_m_s < 0.158


def test_current_saturates_at_rating() -> None:
    rated = Plant(IDEAL, 0.02)
    over = Plant(IDEAL, 0.02)
    for _ in range(100):
        rated.step(P.rated_current_a, 10.0, DT)
        over.step(3.0 * P.rated_current_a, 10.0, DT)
        assert over.state() == rated.state()
    assert rated.state()[0] == pytest.approx(P.spool_gain_m_per_a * P.rated_current_a, rel=1e-9)
    neg = Plant(IDEAL, 0.06)
    neg_over = Plant(IDEAL, 0.06)
    run(neg, -P.rated_current_a, 0.0, 0.05)
    run(neg_over, -10.0 * P.rated_current_a, 0.0, 0.05)
    assert neg.state() == neg_over.state()


def test_spool_first_order_lag() -> None:
    plant = Plant(IDEAL, 0.03)
    i_a = 0.5 * P.rated_current_a
    target = P.spool_gain_m_per_a * i_a
    tau = P.spool_time_constant_s
    for k in range(1, 11):
        plant.step(i_a, 0.0, DT)
        expected = target * (1.0 - math.exp(-k * DT / tau))
        assert plant.state()[0] == pytest.approx(expected, rel=1e-12)
    # Two half steps land on the same spool position as one full step.
    a, b = Plant(IDEAL, 0.03), Plant(IDEAL, 0.03)
    a.step(i_a, 0.0, DT)
    b.step(i_a, 0.0, DT / 2)
    b.step(i_a, 0.0, DT / 2)
    assert b.state()[0] == pytest.approx(a.state()[0], rel=1e-12)
    assert b.x_m == pytest.approx(a.x_m, abs=1e-12)


def test_set_state_round_trip_and_continuation() -> None:
    a = Plant(P, 0.03)
    run(a, 0.3 * P.rated_current_a, 20.0, 0.05)
    snap = a.state()
    b = Plant(P)
    b.set_state(*snap)
    assert b.state() == snap
    run(a, -0.2 * P.rated_current_a, 20.0, 0.05)
    run(b, -0.2 * P.rated_current_a, 20.0, 0.05)
    assert b.state() == a.state()
    b.set_state(0.0, 0.0, -0.01, -0.1)              # below the stroke: clamped onto the stop
    assert b.x_m == 0.0 and b.v_m_s == 0.0 and b.at_end_stop and b.end_stop_hits == 0


def test_rejects_bad_step_and_params() -> None:
    plant = Plant(P)
    with pytest.raises(ValueError):
        plant.step(0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Plant(dataclasses.replace(P, mass_kg=0.0))


# ------------------------------------------------------------- where a real rig differs

def test_null_bias_moves_the_spool_centre() -> None:
    """With i = -bias the spool stays centred and the piston holds (but for the leakage under
    the spring); with i = 0 it drifts at the bias' share of the rated speed."""
    biased = dataclasses.replace(P, valve_null_bias_a=0.4e-3)   # +2 % of rated
    held = Plant(biased, 0.0375)
    run(held, -biased.valve_null_bias_a, 0.0, 0.2)
    assert held.state()[0] == pytest.approx(0.0, abs=1e-15) and abs(held.x_m - 0.0375) < 5e-5
    drift = Plant(biased, 0.0375)
    run(drift, 0.0, 0.0, 0.2)
    assert drift.state()[0] == pytest.approx(P.spool_gain_m_per_a * biased.valve_null_bias_a, rel=1e-9)
    assert drift.x_m - 0.0375 > 2e-4


def test_seal_friction_opposes_motion_with_the_stribeck_level() -> None:
    """The friction law: Fs at low speed (beyond the smoothing), Fc at speed, odd in v; and a
    piston pushed at constant speed settles where Ap P_L = b v + k x + F_friction(v)."""
    vs = P.friction_smoothing_m_s
    assert P.seal_friction_n(0.0) == 0.0
    assert P.seal_friction_n(-0.1) == pytest.approx(-P.seal_friction_n(0.1))
    assert P.seal_friction_n(0.1) == pytest.approx(P.coulomb_friction_n, rel=2e-3)
    assert P.seal_friction_n(10 * vs) < P.static_friction_n
    assert P.seal_friction_n(10 * vs) > P.coulomb_friction_n
    with_friction = Plant(P, 0.01)
    without = Plant(IDEAL, 0.01)
    run(with_friction, 0.3 * P.rated_current_a - P.valve_null_bias_a, 0.0, 0.08)
    run(without, 0.3 * P.rated_current_a, 0.0, 0.08)
    extra = P.piston_area_m2 * (with_friction.state()[1] - without.state()[1])
    assert extra == pytest.approx(P.seal_friction_n(with_friction.v_m_s), rel=0.05)


# ------------------------------------------------------------- the compiled kernel

def _varied_runs() -> list[str]:
    """Every step's state (hex floats), stop flag and hit count over rigs and inputs that take
    each branch of the kernel: end-stop hits and releases, forces beyond Ap Ps (P_L at the
    bound), seal friction on and off, an ideal valve (tau = 0), a null bias, dt changing."""
    rigs = [P, IDEAL, REAL, dataclasses.replace(P, spool_time_constant_s=0.0),
            dataclasses.replace(IDEAL, spool_time_constant_s=0.0)]
    lines = []
    for seed, p in enumerate(rigs):
        rng = random.Random(seed)
        plant = Plant(p, 0.5 * p.stroke_m)
        f_max = 2.0 * p.piston_area_m2 * p.supply_pressure_pa
        i_a = force = 0.0
        for k in range(1200):
            if k % 150 == 0:       # each way in turn, long enough to reach a stop now and then
                i_a = (-1.0) ** (k // 300) * rng.uniform(0.6, 1.5) * p.rated_current_a
                force = rng.choice([0.0, 0.0, rng.uniform(-400.0, 400.0), rng.uniform(-f_max, f_max)])
            dt = DT if k < 800 else rng.choice([0.5 * DT, DT, 2.0 * DT])
            plant.step(i_a + rng.uniform(-0.3, 0.3) * p.rated_current_a, force, dt)
            if k == 600:
                plant.set_state(*plant.state())
            lines.append(" ".join(v.hex() for v in plant.state())
                         + f" {plant.at_end_stop:d} {plant.end_stop_hits}")
        assert plant.end_stop_hits >= 2, f"rig {seed}: too few end-stop hits to cover the stops"
    return lines


def test_compiled_kernel_matches_the_interpreted_one_bit_for_bit() -> None:
    """The same kernel run as Python (RTCTL_JIT=0, in a fresh interpreter) is the reference:
    the compiled code must give every step's state to the last bit."""
    if not JIT_ENABLED:
        pytest.skip("the kernels run as Python here: nothing compiled to compare")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import rtctl.core.jit, test_plant; "
            "assert not rtctl.core.jit.JIT_ENABLED; print('\\n'.join(test_plant._varied_runs()))")
    proc = subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parent)],
                          env=dict(os.environ, RTCTL_JIT="0"), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    reference = proc.stdout.splitlines()
    compiled = _varied_runs()
    assert len(reference) == len(compiled) == 5 * 1200
    mismatch = next((k for k, (a, b) in enumerate(zip(compiled, reference)) if a != b), None)
    assert mismatch is None, f"step {mismatch}: compiled {compiled[mismatch]} != interpreted {reference[mismatch]}"
