"""State observer: gain checks, loop-rate discretisation, convergence on the plant simulator."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from support.gains import parse_observer
from rtctl.hil.plant.disturbance import Disturbance
from rtctl.hil.plant.encoder import Encoder
from rtctl.core.params import DisturbanceParams, EncoderParams
from rtctl.hil.plant.hydraulics import Plant
from rtctl.controllers.model import third_order_model
from rtctl.controllers.observer_gains import LEVANT_COEFFS, ObserverGains, check_gains, eq22_bound, warn_gains
from rtctl.controllers.observers import SlidingModeObserver
from rtctl.core.schema import ConfigError
from rtctl.studies.tuning import exact_zoh
from support.smc import RESOLUTION_M, make_params

DT = 1e-3
# Paper-variant gains matched to Levant's at one count of error (e0 = 1e-5 m, L = 1e5 m/s^3):
# mu1 = 2 L^(1/3) e0^(1/6), mu2 = 2.12 L^(2/3) e0^(-1/6), mu3 = 1.1 L.
PAPER = ObserverGains("paper", 13.6, 3.11e4, 1.1e5, 3e4, substeps=4, model_valve_lag=True)
LEVANT = ObserverGains.levant(1e5, substeps=4, disturbance_bound_m_s3=3e4, model_valve_lag=True)


# --- configuration and the Eq. 22 check -----------------------------------------------------

def test_levant_gains_scale_with_L():
    g = ObserverGains.levant(8e3)
    k1, k2, k3 = LEVANT_COEFFS
    assert (g.mu1, g.mu2, g.mu3) == pytest.approx((k1 * 20.0, k2 * 400.0, k3 * 8e3))
    assert g.disturbance_bound_m_s3 == 8e3 and g.variant == "levant"


def test_the_section_reads_both_forms_and_rejects_mistakes():
    g = parse_observer({"variant": "levant", "lipschitz_m_s3": 1e5, "substeps": 4,
                                   "model_valve_lag": True, "disturbance_bound_m_s3": 3e4})
    assert g == LEVANT
    p = parse_observer({"variant": "paper", "mu1": 13.6, "mu2": 3.11e4, "mu3": 1.1e5,
                                   "disturbance_bound_m_s3": 3e4, "substeps": 4,
                                   "model_valve_lag": True})
    assert p == PAPER
    for bad, word in (({"lipschitz_m_s3": 1e4, "mu1": 1.0}, "not both"),
                      ({"variant": "paper", "lipschitz_m_s3": 1e4}, "levant"),
                      ({"variant": "paper", "mu1": 1.0, "mu2": 1.0}, "mu1, mu2 and mu3"),
                      ({"lipschitz_m_s3": 1e4, "gain": 2}, "unknown key"),
                      ({"lipschitz_m_s3": 1e4, "substeps": 0}, "substeps"),
                      ({"variant": "sliding", "lipschitz_m_s3": 1e4}, "variant")):
        with pytest.raises(ConfigError, match=word):
            parse_observer(bad)


def test_eq22_bound_reads_as_davila():
    # sqrt(2 / (mu3 - C_h)) (mu3 + C_h) at p -> 0: sqrt(2 / 8e4) * 1.4e5 = 700
    assert eq22_bound(1.1e5, 3e4) == pytest.approx(700.0)
    assert eq22_bound(1.1e5, 3e4, p=0.5) == pytest.approx(2100.0)
    assert eq22_bound(3e4, 3e4) == math.inf


def test_check_gains_flags_each_violated_condition():
    ok = ObserverGains("paper", 800.0, 800.0, 1.1e5, 3e4)
    assert check_gains(ok) == ()
    # the matched gains that work at 1 kHz violate Eq. 22 on mu1 (13.6 < 700), not on mu2
    msgs = check_gains(PAPER)
    assert len(msgs) == 1 and msgs[0].startswith("mu1") and "Eq. 22" in msgs[0]
    low = ObserverGains("paper", 800.0, 800.0, 2e4, 3e4)
    assert any(m.startswith("mu3") for m in check_gains(low))
    assert check_gains(LEVANT) == ()
    weak = ObserverGains("levant", LEVANT.mu1 * 0.5, LEVANT.mu2, LEVANT.mu3, 3e4)
    assert len(check_gains(weak)) == 1 and "mu1" in check_gains(weak)[0]
    small_l = ObserverGains.levant(1e4, disturbance_bound_m_s3=3e4)
    assert any(m.startswith("mu3") for m in check_gains(small_l))


def test_warn_gains_warns_once_per_violation():
    with pytest.warns(UserWarning, match="Eq. 22") as rec:
        warn_gains(PAPER, "smc-sob")
    assert len(rec) == 1 and "smc-sob" in str(rec[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_gains(LEVANT) == ()


# --- discretisation at the loop rate on the stiff model -------------------------------------

def test_explicit_euler_of_the_physical_model_is_unstable_at_1khz():
    """Why the observer runs in canonical coordinates: I + h A has |eig| > 1 at h = 1 ms."""
    m = third_order_model(make_params())
    a = np.array([[0, 1, 0], [0, 0, 1], [-m.a1, -m.a2, -m.a3]])
    assert max(abs(np.linalg.eigvals(np.eye(3) + DT * a))) > 2.0
    assert max(abs(np.linalg.eigvals(np.eye(3) + 1e-5 * a))) < 1.0


def _ideal_run(gains, n_steps=2000):
    """Nominal model, exact ZOH, unquantised y, observer seeded on the true state."""
    m = third_order_model(make_params())
    phi, gam = exact_zoh(m, DT)
    obs = SlidingModeObserver(m, gains)
    x = np.array([0.03, 0.0, 0.0])
    obs.reset(x[0])
    err = np.zeros((n_steps, 3))
    for k in range(n_steps):
        u = 3e-3 * math.sin(2 * math.pi * 2.0 * k * DT)
        x = phi @ x + gam * (m.k_u * u)
        obs.step(float(x[0]), u, DT)
        err[k] = (x[0] - obs.x1, x[1] - obs.x2, x[2] - obs.x3)
    return np.max(np.abs(err[100:]), axis=0)


@pytest.mark.parametrize("lip", [3e4, 1e5])
@pytest.mark.parametrize("substeps", [1, 4])
def test_levant_observer_reaches_its_homogeneous_accuracy_at_1khz(lip, substeps):
    """On the stiff model at h = 1 ms the errors are the differentiator's floor, |e_i| ~ L hs^(3-i)."""
    hs = DT / substeps
    e = _ideal_run(ObserverGains.levant(lip, substeps))
    assert np.all(np.isfinite(e))
    for i in range(3):
        assert e[i] < 3.0 * lip * hs ** (3 - i), f"state {i + 1}"
    if substeps > 1:   # and sub-steps shrink it
        assert e[0] < 0.1 * _ideal_run(ObserverGains.levant(lip, 1))[0]


def test_paper_observer_needs_substeps_at_1khz():
    ideal = ObserverGains(PAPER.variant, PAPER.mu1, PAPER.mu2, PAPER.mu3, PAPER.disturbance_bound_m_s3,
                          substeps=4)
    e = _ideal_run(ideal)
    assert e[0] < 1e-5 and e[1] < 2e-2          # within a count; a 24 mm/s swing
    one = ObserverGains(PAPER.variant, PAPER.mu1, PAPER.mu2, PAPER.mu3, PAPER.disturbance_bound_m_s3)
    assert not _ideal_run(one)[0] < 1e-3          # the same gains with one step per period diverge


# --- convergence on the plant simulator -----------------------------------------------------

def _open_loop(gains, noise_std_m, seed_dx_m=3e-5, seed_dv_m_s=0.1, duration_s=1.5):
    """Plant driven by a 3 mA, 2 Hz current under the water-flow disturbance; observer seeded off."""
    p = make_params()
    m = third_order_model(p)
    plant = Plant(p, 0.0375)
    enc = Encoder(EncoderParams(RESOLUTION_M, noise_std_m, 0, seed=3))
    dist = Disturbance(DisturbanceParams(150.0, 80.0, 0.3, 40.0, 8.0, seed=5), DT)
    obs = SlidingModeObserver(m, gains, None, p.spool_time_constant_s)
    u = 0.0
    for k in range(200):                    # bring the plant to a steady motion first
        u = 1e-4 + 3e-3 * math.sin(2 * math.pi * 2.0 * k * DT)
        plant.step(u, dist.force_n(k * DT), DT)
    obs.reset(enc.sample(plant.x_m) + seed_dx_m, plant.v_m_s + seed_dv_m_s, 0.0, 0.0, u)
    e1, e2 = [], []
    for k in range(200, 200 + int(duration_s / DT)):
        u = 1e-4 + 3e-3 * math.sin(2 * math.pi * 2.0 * k * DT)
        plant.step(u, dist.force_n(k * DT), DT)
        obs.step(enc.sample(plant.x_m), u, DT)
        e1.append(plant.x_m - obs.x1)
        e2.append(plant.v_m_s - obs.x2)
    return np.array(e1), np.array(e2)


@pytest.mark.parametrize("gains", [PAPER, LEVANT], ids=["paper", "levant"])
@pytest.mark.parametrize("noise_counts", [0.0, 0.5])
def test_observer_converges_on_the_plant_from_a_wrong_state(gains, noise_counts):
    """Seeded 3 counts and 100 mm/s off (in xi3 that is a2 * 3e-5 ~ 240 m/s^2), quantised and
    noisy encoder, water-flow disturbance, spool lag: the estimates settle to the observer's floor."""
    e1, e2 = _open_loop(gains, noise_counts * RESOLUTION_M)
    assert np.all(np.isfinite(e1)) and np.all(np.isfinite(e2))
    late = slice(500, None)                                # after 0.5 s
    assert np.max(np.abs(e1[late])) < (3.0 + 4.0 * noise_counts) * RESOLUTION_M
    # 15 % of the seed error; the floor is L hs^2 ~ 6 mm/s at L = 1e5, hs = 0.25 ms
    assert np.sqrt(np.mean(e2[late] ** 2)) < 1.5e-2


def test_valve_lag_needs_a_time_constant():
    with pytest.raises(ValueError, match="spool time constant"):
        SlidingModeObserver(third_order_model(make_params()), LEVANT, None, 0.0)
