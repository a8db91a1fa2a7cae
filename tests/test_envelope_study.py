"""The envelope study (`rtctl robustness --envelope`) and the faults it injects.

The new device-side faults (a frozen or rewound device clock, a stuck valve spool) act in the
device core and the simulated servo behind the loopback driver and the virtual DSP; the
host-side ones (a sign error, a diverging observer) wrap the controller. Each is shown to do
what its name says, and to be detected within the bound docs/safety.md documents for it
(rtctl.studies.envelope_faults.detection_bound_s). The departure check of the runaway
supervision is judged on the sequences that tell a sign error from a load the controller is
turning round against.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import run_main, shipped_config
from rtctl.core.schema import ConfigError
from rtctl.hil.plant.faults import parse_faults
from rtctl.reference.scenario import load_scenario
from rtctl.runtime.bounds import SafetyBounds
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.studies.envelope_faults import detection_bound_s, injection_outcome
from rtctl.studies.envelope_study import load_scale_cap
from rtctl.studies.hil_run import run_hil
from rtctl.studies.uncertainty import WEAK_EDGES, corner_variants

DT = 1e-3


def _step():
    cfg = shipped_config()
    return cfg, load_scenario("step", cfg.plant.stroke_m)


def test_the_corners_take_every_edge_of_the_set():
    cfg, sc = _step()
    low, high, weak = corner_variants(cfg, sc, 7)
    assert [v.index for v in (low, high, weak)] == [7, 8, 9]
    for r in cfg.uncertainty.ranges:
        f_low, f_high = (low.factors.get(r.name), high.factors.get(r.name))
        if r.kind == "factor":
            assert f_low == pytest.approx(r.low) and f_high == pytest.approx(r.high)
            edge = r.low if WEAK_EDGES[r.name] == 0.0 else r.high
            assert weak.factors[r.name] == pytest.approx(edge)
        else:
            assert low.values[r.name] == pytest.approx(r.low) and high.values[r.name] == pytest.approx(r.high)


def test_the_disturbance_scale_keeps_the_load_scenarios_inside_the_envelope():
    """load-step swings 6 kN, the envelope's 0.85 x 7.07 kN = 6.01 kN: a drawn scale of 1.3 would
    make it 7.8 kN. The water-flow scenarios are far inside it and keep the set's scale."""
    cfg = shipped_config()
    stall = cfg.model.piston_area_m2 * cfg.model.supply_pressure_pa
    cap = load_scale_cap(cfg, load_scenario("load-step", cfg.plant.stroke_m))
    assert cap == pytest.approx(cfg.envelope.load_step_share * stall / 6000.0)
    assert load_scale_cap(cfg, load_scenario("zigzag", cfg.plant.stroke_m)) > 1.3


@pytest.mark.parametrize("kind", ["clock-freeze", "clock-rewind"])
def test_a_frozen_or_rewound_device_clock_is_a_clock_fault_at_its_first_frame(kind):
    cfg, sc = _step()
    (spec,) = parse_faults([f"{kind}@0.4"])
    run = run_hil(cfg, sc, "smc-sdob", duration_s=1.0, faults=(spec,))
    assert run.result.fault is not None and run.result.fault.code == "clock", run.result.fault
    out = injection_outcome(cfg, run, spec)
    assert out["within_bound"] and out["latency_ms"] <= detection_bound_s(cfg, kind, DT) * 1e3
    assert out["excursion_mm"] <= 1.0, out   # the device holds where it went safe


def test_a_stuck_spool_no_longer_follows_the_current():
    """Valve-stuck at rest holding mid-stroke: the spool stays put, so the piston's speed does not
    change when the command reverses."""
    from rtctl.hil.plant import faults as F
    from rtctl.hil.plant.servo import SimulatedServo
    from rtctl.drivers.wire.protocol import STATE_ENABLED

    cfg = shipped_config()
    servo = SimulatedServo(cfg.plant, cfg.encoder, DT, x0_m=0.03)
    dev = servo.device
    for k in range(60):
        dev.command(k + 1, True, 4e-3, servo.time_s)
        if k == 40:
            dev.inject(F.VALVE_STUCK)
        servo.step()
    assert dev.state == STATE_ENABLED
    x0, v0 = servo.plant.x_m, servo.plant.v_m_s
    for k in range(60, 90):
        dev.command(k + 1, True, -20e-3, servo.time_s)
        servo.step()
    assert v0 > 0.02 and servo.plant.v_m_s == pytest.approx(v0, rel=0.05)
    assert servo.plant.x_m > x0


@pytest.mark.parametrize("controller", ["pid", "smc-sob", "smc-sdob"])
def test_a_sign_error_is_caught_as_a_departure_before_any_end_stop(controller):
    """Mid-move the law's output changes sign: the piston runs away from the reference at the
    valve's speed (~120-160 mm/s), beyond the 72 mm/s a 6 kN load step leaks at the set's
    leakiest rig. The departure check trips within the spool lag and a few mm; the SMCs hand
    over to the PID, the PID (its own fallback) latches and the device holds."""
    cfg, sc = _step()
    (spec,) = parse_faults(["sign-error@0.4"])
    run = run_hil(cfg, sc, controller, duration_s=2.0, faults=(spec,))
    assert run.runaway is not None and "departure" in run.runaway["cause"], run.runaway
    out = injection_outcome(cfg, run, spec)
    assert out["within_bound"] and not out["end_stop"] and not out["soft_zone"], out
    assert out["latency_ms"] < 150.0
    assert out["excursion_mm"] <= 1.0, out


def test_a_diverging_observer_is_caught_by_its_innovation():
    cfg, sc = _step()
    (spec,) = parse_faults(["observer-divergence@0.4"])
    run = run_hil(cfg, sc, "smc-sob", duration_s=2.0, faults=(spec,))
    assert run.runaway is not None and "innovation" in run.runaway["cause"]
    out = injection_outcome(cfg, run, spec)
    assert out["within_bound"] and out["outcome"] == "fallback" and not out["end_stop"], out


def test_an_observer_fault_needs_an_observer():
    cfg, sc = _step()
    with pytest.raises(ConfigError, match="pid has no state observer"):
        run_hil(cfg, sc, "pid", duration_s=1.0, faults=parse_faults(["observer-divergence@0.4"]))


# --- the departure check ------------------------------------------------------------------

def _monitor():
    cfg = shipped_config()
    bounds = SafetyBounds.from_config(cfg, DT)
    return RunawayMonitor(cfg.safety, DT, bounds), bounds


def _drive(mon, n, r, y0, v, u_of, kv=0.0, u_held=0.0):
    """n cycles holding reference r, the piston from y0 at speed v plus kv (m/s per A) times the
    current's change from u_held (the valve's answer to it), the current u_of(k, e)."""
    y = y0
    for k in range(n):
        e = r - y
        u = u_of(k, e)
        code = mon.check(r, y, None, k * DT, u)
        if code:
            return k, code
        y += (v + kv * (u - u_held)) * DT
    return None, 0


def test_the_current_driving_the_piston_away_trips_within_the_lag_and_a_few_mm():
    mon, b = _monitor()
    v = -0.150                                     # away from r = 37.5 mm, at the valve's speed
    k, code = _drive(mon, 200, 0.0375, 0.0374, v, lambda k, e: -0.02)
    assert code == RunawayMonitor.DEPARTURE
    # the margin must be passed at the excess speed, and not before the lag
    expect = max(b.move_lag_s, b.away_margin_m / (-v - b.away_speed_m_s))
    assert k * DT == pytest.approx(expect, abs=3 * DT)


def test_a_controller_turning_round_against_a_load_step_is_no_departure():
    """After a 6 kN reversal the current that held the old load (-15 mA, against a leak it
    balanced) pushes the wrong way and the piston gives at the new leak's speed, 0.9 of what the
    set's leakiest rig makes of the step; a sane law (here 0.53 mA/mm, the shipped PID's kp)
    eases its current as the error grows, and the valve (7.9 mm/s per mA) takes it back."""
    mon, b = _monitor()
    gain = 0.53e-3 / 1e-3
    k, code = _drive(mon, 2000, 0.0375, 0.0374, -0.9 * b.away_speed_m_s,
                     lambda k, e: -0.015 + gain * max(0.0, e), kv=7.9, u_held=-0.015)
    # (this soft law, without an integral, settles 15 mm off: the tracking bound's business)
    assert code != RunawayMonitor.DEPARTURE, mon.describe(code)


def test_a_load_that_pushes_no_faster_than_its_leak_is_no_departure():
    mon, b = _monitor()
    k, code = _drive(mon, 150, 0.0375, 0.0374, -0.9 * b.away_speed_m_s, lambda k, e: -0.02)
    assert code == 0, mon.describe(code)


# --- the command ---------------------------------------------------------------------------

def test_the_envelope_study_reports_both_campaigns(tmp_path):
    """One sampled rig, the corners and the nominal plant: 5 rigs x 6 scenarios of false trips
    and, for one fault kind, the two injection phases."""
    out = tmp_path / "study"
    p = run_main("robustness", "--envelope", "--samples", "1", "--fault-samples", "1",
                 "--fault-kinds", "jump", "--controller", "smc-sdob", "--workers", "1", "--no-progress",
                 "--json", "--out", str(out))
    assert p.returncode == 0, p.stderr
    agg = json.loads(p.stdout)
    (ft,) = agg["false_trips"]
    assert ft["runs"] == 6 * 5 and ft["controller"] == "smc-sdob" and ft["rate_hz"] == 1000.0
    assert {r["scenario"] for r in agg["faults"]} == {"step", "hold-loaded"}
    step = next(r for r in agg["faults"] if r["scenario"] == "step")
    assert step["runs"] + step["failed_before"] == 5 and step["detected"] == step["runs"]
    assert math.isclose(step["bound_ms"], 2.0)
    assert (out / "report.md").read_text().startswith("# Envelope study")
    saved = json.loads((out / "envelope.json").read_text())
    assert len(saved["runs"]) == agg["runs"]


@pytest.mark.parametrize("args, message", [
    (["--envelope", "--scenario", "step"], "--envelope runs its own scenarios"),
    (["--rates", "500"], "belong to --envelope"),
    (["--envelope", "--rates", "100"], "outside the envelope's 250-2000 Hz"),
    (["--envelope", "--rates", "0.5"], "must lie within"),
    (["--envelope", "--fault-kinds", "nan,bogus"], "choose from"),
])
def test_envelope_options_are_checked_before_any_run(args, message):
    p = run_main("robustness", *args)
    assert p.returncode == 2 and message in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) <= 2


def test_under_the_envelopes_sustained_load_the_hold_takes_over_without_a_bump():
    """Holding 37.5 mm under 4.95 kN (0.7 of stall) the controller's current (~4.6 mA) lies within
    the hold's 5 mA clamp: the device's integral starts from it, and the nozzle stays where it
    went safe (an empty integral let the load push it 1.2 mm before the hold caught up)."""
    cfg = shipped_config()
    sc = load_scenario("hold-loaded", cfg.plant.stroke_m)
    for kind in ("jump", "link-loss", "stale"):
        (spec,) = parse_faults([f"{kind}@2.0"])
        run = run_hil(cfg, sc, "pid", faults=(spec,))
        out = injection_outcome(cfg, run, spec)
        assert out["outcome"] == "fault" and out["window_s"] >= 10.0 - 1e-9, out
        assert out["excursion_mm"] <= 0.05, out
