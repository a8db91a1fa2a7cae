"""The identification's segment simulation (rtctl/studies/identification/simulate.py: the plant's own
kernel) against `Plant.step`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from conftest import shipped_config
from rtctl.hil.plant.hydraulics import Plant
from rtctl.studies.identification.segments import fit_substeps
from rtctl.studies.identification.simulate import quasi_static, simulate_segments, spool_positions

PERIOD = 1e-3


def _inputs(n: int = 2500, seed: int = 3) -> np.ndarray:
    """Slow and fast sines plus noise, within the rating, through zero many times (~+-5 mm of travel)."""
    rng = np.random.default_rng(seed)
    t = PERIOD * np.arange(n)
    return (5e-3 * np.sin(2 * np.pi * 1.3 * t) + 2e-3 * np.sin(2 * np.pi * 60.0 * t)
            + rng.normal(0.0, 5e-4, n))


def _plants():
    base = shipped_config().plant
    yield base
    # off-nominal: bias, slow spool, heavy friction, leakage, soft oil
    yield dataclasses.replace(base, valve_null_bias_a=-3e-4, spool_time_constant_s=3.5e-3,
                              coulomb_friction_n=90.0, static_friction_n=126.0,
                              leakage_m5_per_n_s=5e-12, bulk_modulus_pa=4e8)


def _plant_run(p, u, start, length, x0, xv0, P0, v0) -> np.ndarray:
    plant = Plant(p)
    plant.set_state(xv0, P0, x0, v0)
    xs = [plant.x_m]
    for k in range(length):
        plant.step(float(u[start + k]), 0.0, PERIOD)
        xs.append(plant.x_m)
    return np.array(xs)


def _quasi_static(p, xv0: float, x0: float) -> tuple[float, float]:
    """The segment start of simulate_segments (`quasi_static`), written out with floats."""
    kq = p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3)
    P = v = 0.0
    for _ in range(4):
        a = p.supply_pressure_pa - P if xv0 >= 0.0 else p.supply_pressure_pa + P
        v = (kq * xv0 * math.sqrt(max(a, 0.0)) - p.leakage_m5_per_n_s * P) / p.piston_area_m2
        P = (p.spring_n_per_m * x0 + p.damping_n_s_per_m * v + p.seal_friction_n(v)) / p.piston_area_m2
    return P, v


@pytest.mark.parametrize("index", [0, 1])
def test_segments_match_plant_step(index):
    p = list(_plants())[index]
    u = _inputs()
    starts = np.array([50, 700, 1500])
    x0 = np.array([0.02, 0.0375, 0.05])
    length = 400
    probe = Plant(p, 0.5 * p.stroke_m)     # the RK4 sub-steps per period Plant chooses (its own rule)
    probe.step(0.0, 0.0, PERIOD)
    n = probe.substeps_per_step
    sims = simulate_segments([p, p], u, starts, length, x0, PERIOD, n)
    xv, _ = spool_positions(p, u, PERIOD)
    P_start, v_start = quasi_static([p], xv[starts][None, :], x0)
    for j, a in enumerate(starts):
        P0, v0 = _quasi_static(p, xv[a], x0[j])
        assert P_start[0, j] == pytest.approx(P0, rel=1e-12, abs=1e-6)
        assert v_start[0, j] == pytest.approx(v0, rel=1e-12, abs=1e-18)
        ref = _plant_run(p, u, a, length, x0[j], xv[a], P0, v0)
        assert np.ptp(ref) > 2e-3          # the piston really moves (mm), through reversals
        assert np.max(np.abs(sims[0, j] - ref)) < 1e-12
        # the plant's own kernel from the same start: equal bit for bit
        same_start = _plant_run(p, u, a, length, x0[j], xv[a], P_start[0, j], v_start[0, j])
        assert np.array_equal(sims[0, j], same_start)
        assert np.array_equal(sims[0, j], sims[1, j])
        # the fit's coarser sub-step stays within 0.05 um (0.005 counts) of the plant's
        coarse = simulate_segments([p], u, starts[j:j + 1], length, x0[j:j + 1], PERIOD, fit_substeps(p, PERIOD))
        assert fit_substeps(p, PERIOD) < n
        assert np.max(np.abs(coarse[0, 0] - ref)) < 5e-8


def test_spool_history_matches_the_plant_spool():
    p = list(_plants())[1]
    u = _inputs(600)
    xv, _ = spool_positions(p, u, PERIOD)
    plant = Plant(p, 0.0375)
    for k in range(600):
        assert plant.state()[0] == pytest.approx(xv[k], rel=1e-9, abs=1e-15)
        plant.step(float(u[k]), 0.0, PERIOD)
