"""Issue 10's done-when: identification on hidden plants drawn from the default uncertainty set.

Eight plants (Latin hypercube, fixed seed) are simulated; the fit sees only each plant's logs
(the identify scenario under PID; validation on a PID run of the tracking reference, flow
off) and starts from the shipped nominal model. Targets: flow gain within 3 %, null bias
within 0.05 mA, spool time constant within 25 %, validation fit >= 95 %. Then S/D-Ob runs on
each plant (with its water-flow disturbance) with the identified model: step steady error
<= 0.02 mm and tracking max error <= 1 mm; a plant where it misses them must be one where
S/D-Ob misses them even with the plant itself as its model (then the identified model must
still beat the nominal one), or one that needs the hydraulic mode the log cannot show (bulk
modulus and mass, held at nominal: the identified model with the plant's own must meet them).
`rtctl identify-study --samples 8 --seed 2026` prints the per-plant table.
"""

from __future__ import annotations

import dataclasses
import os

import pytest

from conftest import CONFIGS, shipped_config
from rtctl.studies.identification.study import evaluate_model, study_rows, table
from rtctl.reference.scenario import load_scenario
from rtctl.studies.uncertainty import apply_variant, latin_hypercube

N_PLANTS, SEED = 8, 2026
# RTCTL_IDENTIFY_PLANTS=0,4 runs a subset (a quicker look while developing); the suite runs all
SUBSET = [int(i) for i in os.environ.get("RTCTL_IDENTIFY_PLANTS", "").split(",") if i.strip()]
STEP_MM, TRACKING_MM = 0.02, 1.0


@pytest.fixture(scope="module")
def rows():
    """The plants' rows, two at a time on a process pool (~25 s of one core each)."""
    cfg = shipped_config()
    variants = latin_hypercube(cfg, load_scenario("identify", cfg.plant.stroke_m), N_PLANTS, SEED)
    picked = [v for v in variants if not SUBSET or v.index in SUBSET]
    out = []
    for v, row in zip(picked, study_rows(str(CONFIGS / "testbed.yaml"), N_PLANTS, SEED,
                                         indices=[v.index for v in picked], workers=2)):
        assert row["variant"] == v.index
        out.append((v, row))
        print("\n" + table([row]).splitlines()[-1], flush=True)   # the table, with -s
    return out


def test_identified_parameters_meet_the_targets(rows):
    bad = []
    for v, r in rows:
        t, val = r["truth"], r["values"]
        ok = (abs(r["flow_error_percent"]) <= 3.0 and abs(r["bias_error_ma"]) <= 0.05
              and abs(r["tau_error_percent"]) <= 25.0 and r["validation_fit_percent"] >= 95.0)
        # the fit was not handed the truth: it started from the shipped nominal model
        assert r["fit"].prior["rated_flow_l_min"] == pytest.approx(6.70)
        if not ok:
            bad.append((v.index, t, val, r["validation_fit_percent"]))
    assert not bad, bad


def _meets(m: dict) -> bool:
    return m["step"] <= STEP_MM and m["tracking"] <= TRACKING_MM


def test_sdob_with_the_identified_model(rows):
    """Each plant that misses the targets with the identified model is accounted for:
    either S/D-Ob misses them even with the plant itself as its model (its own robustness is
    the limit: then the identified model must still do better than the nominal one), or the
    missing piece is the hydraulic mode the log cannot show (the identified model with the
    plant's bulk modulus and mass must then meet them)."""
    cfg = shipped_config()
    unexplained = []
    for v, r in rows:
        if _meets(r["identified"]):
            continue
        truth, _ = apply_variant(cfg, load_scenario("identify", cfg.plant.stroke_m), v)
        best = evaluate_model(cfg, v, truth.plant)
        if not _meets(best):
            if not r["identified"]["tracking"] < r["nominal"]["tracking"]:
                unexplained.append((v.index, "controller-limited, identified not better", r, best))
            continue
        model = dataclasses.replace(r["fit"].params, bulk_modulus_pa=truth.plant.bulk_modulus_pa,
                                    mass_kg=truth.plant.mass_kg)
        with_mode = evaluate_model(cfg, v, model)
        if not _meets(with_mode):
            unexplained.append((v.index, "not the hydraulic mode", r["identified"], with_mode, best))
    assert not unexplained, unexplained
    # The identified model never loses a target the nominal one meets. (Since the observer's
    # input-gain schedule, S/D-Ob meets the targets on these plants with the shipped nominal
    # model as well: the identification is no longer what makes the difference there, and
    # this test does not pretend it is.)
    lost = sum(1 for _, r in rows if _meets(r["nominal"]) and not _meets(r["identified"]))
    assert lost == 0, [(v.index, r["nominal"], r["identified"]) for v, r in rows]
