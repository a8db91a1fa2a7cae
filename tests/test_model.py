"""The control-oriented third-order model against a numerical linearisation of the plant simulator."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.linalg import logm

from rtctl.hil.plant.hydraulics import Plant
from rtctl.controllers.model import disturbance_m_s3, third_order_model
from support.smc import make_params


def _operating_point(p, x0=0.04, xv0=1e-9):
    """Spool barely open (the flow slope is then k_u's one-sided one, Kc ~ 0), P_L and v balanced."""
    kq = p.discharge_coeff * p.area_gradient_m / math.sqrt(p.density_kg_m3)
    pl = p.spring_n_per_m * x0 / p.piston_area_m2
    v = 0.0
    for _ in range(50):
        v = (kq * xv0 * math.sqrt(p.supply_pressure_pa - pl) - p.leakage_m5_per_n_s * pl) / p.piston_area_m2
        pl = (p.damping_n_s_per_m * v + p.spring_n_per_m * x0) / p.piston_area_m2
    return np.array([xv0, pl, x0, v])


def _jacobian(p, s0, dt=2e-6):
    """Continuous-time A (states xv, P_L, x, v) and E (force input) of the plant at s0.

    The force is appended as a constant state, so that logm of the one-step map gives
    [[A, E], [0, 0]] exactly.
    """
    i0 = s0[0] / p.spool_gain_m_per_a
    plant = Plant(p, s0[2])
    z0 = np.append(s0, 0.0)
    scale = np.array([1e-11, 50.0, 1e-6, 1e-4, 1.0])

    def step(z):
        plant.set_state(*z[:4])
        plant.step(i0, z[4], dt)
        return np.array([*plant.state(), z[4]])

    phi = np.zeros((5, 5))
    for j in range(5):
        d = np.zeros(5)
        d[j] = scale[j]
        phi[:, j] = (step(z0 + d) - step(z0 - d)) / (2 * scale[j])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # logm's error estimate, ~1e-12
        a = np.real(logm(phi)) / dt
    return a[:4, :4], a[:4, 4]


@pytest.fixture(scope="module")
def linearised():
    p = make_params()
    s0 = _operating_point(p)
    a, e = _jacobian(p, s0)
    return p, s0, a, e


def test_plant_state_order_is_what_the_linearisation_assumes():
    plant = Plant(make_params(), 0.01)
    plant.set_state(1e-6, 2e5, 0.02, 0.003)
    assert plant.state() == pytest.approx((1e-6, 2e5, 0.02, 0.003))


def test_a1_a2_a3_are_the_characteristic_polynomial_of_the_linearised_plant(linearised):
    p, s0, a, _ = linearised
    m = third_order_model(p, load_pressure_pa=s0[1])
    blk = a[1:, 1:]                       # (P_L, x, v): spool input removed
    coeffs = np.real(np.poly(blk))        # s^3 + a3 s^2 + a2 s + a1
    assert coeffs[1] == pytest.approx(m.a3, rel=3e-5)
    assert coeffs[2] == pytest.approx(m.a2, rel=1e-6)
    assert coeffs[3] == pytest.approx(m.a1, rel=1e-3)   # the paper drops k: 100 % off


def test_k_u_is_the_linearised_gain_from_current_to_jerk(linearised):
    p, s0, a, _ = linearised
    m = third_order_model(p, load_pressure_pa=s0[1])
    # x''' picks up (Ap/m) dP_L/dxv * xv, and xv = Kv i in steady state
    k_u = a[1, 0] * p.piston_area_m2 / p.mass_kg * p.spool_gain_m_per_a
    assert k_u == pytest.approx(m.k_u, rel=1e-5)
    # P_L matters: the nominal k_u (P_L = 0) differs from the loaded one by sqrt(1 - P_L/Ps)
    assert third_order_model(p).k_u * math.sqrt(1 - s0[1] / p.supply_pressure_pa) == \
        pytest.approx(m.k_u, rel=1e-12)


def test_disturbance_enters_with_the_documented_sign_and_terms(linearised):
    """x(s)/F(s) of the plant equals d(s)/p(s) with d = -(4 beta Ctl F / (m Vt) + F'/m)."""
    p, s0, a, e = linearised
    m = third_order_model(p, load_pressure_pa=s0[1])
    blk, eb = a[1:, 1:], e[1:]
    c = np.array([0.0, 1.0, 0.0])
    for w in (3.0, 300.0, 2500.0):
        s = 1j * w
        plant_tf = c @ np.linalg.solve(s * np.eye(3) - blk, eb)
        d_per_n = disturbance_m_s3(p, 1.0, 0.0) + s * disturbance_m_s3(p, 0.0, 1.0)
        model_tf = d_per_n / (s ** 3 + m.a3 * s ** 2 + m.a2 * s + m.a1)
        assert plant_tf == pytest.approx(model_tf, rel=1e-4)
    assert disturbance_m_s3(p, 150.0, 0.0) < 0.0   # a force opposing travel decelerates


def test_nominal_figures_of_the_test_bed():
    p = make_params()
    m = third_order_model(p)
    # the steady speed per ampere times the rated current is the rated no-load speed
    assert m.velocity_gain_m_s_per_a * p.rated_current_a == pytest.approx(p.max_speed_m_s, rel=2e-3)
    assert m.omega_h_rad_s == pytest.approx(p.hydraulic_natural_freq_rad_s, rel=2e-3)
    # omega_h ~ 2.80e3 rad/s sits at 0.89 of the 1 kHz Nyquist frequency (pi * 1000 rad/s):
    # just below it, not above, at beta_e = 7e8 Pa; above it from beta_e ~ 8.8e8 Pa on.
    assert 0.85 * math.pi * 1000 < m.omega_h_rad_s < math.pi * 1000
    assert third_order_model(make_params(bulk_modulus_pa=1e9)).omega_h_rad_s > math.pi * 1000


def test_canonical_coordinates_move_the_stiff_terms_onto_x1():
    """d/dt (xi1, xi2, xi3) = (xi2 - a3 x1, xi3 - a2 x1, -a1 x1 + k_u u + d) along the model."""
    m = third_order_model(make_params())
    x = np.array([0.03, 0.05, 2.0])
    u, d = 1e-3, -4000.0
    xdot = np.array([x[1], x[2], -(m.a1 * x[0] + m.a2 * x[1] + m.a3 * x[2]) + m.k_u * u + d])
    h = 1e-9
    def canonical(z):   # docs/model.md 4: xi2 = x2 + a3 x1, xi3 = x3 + a3 x2 + a2 x1
        return np.array([z[0], z[1] + m.a3 * z[0], z[2] + m.a3 * z[1] + m.a2 * z[0]])

    xi0 = canonical(x)
    xi1 = canonical(x + h * xdot)
    rate = (xi1 - xi0) / h
    expect = [xi0[1] - m.a3 * x[0], xi0[2] - m.a2 * x[0], -m.a1 * x[0] + m.k_u * u + d]
    assert rate == pytest.approx(expect, rel=1e-5, abs=1e-3)
