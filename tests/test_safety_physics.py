"""A safety layer that knows the rig's physics: one test per row of the issue's list.

Each row was a false trip (or a missed one) of the checks' old counts on the loopback plant
with the controllers' model pinned to the shipped plant values; each test here runs the real
loop (rtctl.studies.hil_run.run_hil, or ControlLoop with the loopback driver) and shows the
row's physics: what the plant really did, and what the derived bound (rtctl.runtime.bounds,
docs/safety.md) makes of it. Scenarios are written here, not taken from configs/scenarios,
so that the same test runs on a tree without them.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from conftest import CONFIGS
from rtctl.config import parse_config
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.core.schema import load_yaml
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil

DT = 1e-3
HOLD = {"type": "hold", "position_mm": 37.5}
WATER = {"constant_n": 150.0, "sine_amplitude_n": 80.0, "sine_frequency_hz": 0.3,
         "turbulence_rms_n": 40.0, "turbulence_bandwidth_hz": 8.0, "seed": 11}


def shipped_data() -> dict:
    return copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))


def pinned(**plant):
    """The test bed with the controllers' model pinned to the shipped plant values and the
    simulated rig changed by `plant` (config keys)."""
    data = shipped_data()
    data["model"] = dict(data["plant"])
    data["plant"].update(plant)
    return parse_config(data, "pinned.yaml")


def scenario(tmp_path, reference: dict, disturbance: dict | None = None, duration_s: float = 2.0,
             x0_mm: float = 37.5, name: str = "row"):
    spec = {"name": name, "duration_s": duration_s, "initial_position_mm": x0_mm, "reference": reference,
            "evaluation": {"kind": "tracking", "from_s": 0.0}}
    if disturbance:
        spec["disturbance"] = disturbance
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return load_scenario(str(path))


def columns(run, *names):
    return tuple(run.recorder.column(n) for n in names)


# --- row 1: holding a 3 kN load step is no frozen encoder ------------------------------------

@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_holding_a_3_kN_load_takes_current_and_is_no_frozen_encoder(tmp_path, controller):
    cfg = pinned()
    sc = scenario(tmp_path, HOLD, {"step_n": 3000.0, "step_time_s": 0.5}, duration_s=2.5)
    run = run_hil(cfg, sc, controller)
    assert run.result.fault is None and run.runaway is None, run.summary()["fault"]
    t, u, y, x = columns(run, "t_s", "u_a", "y_meas_m", "x_true_m")
    # The physics: the held piston passes the leakage Ctl P_L through the valve at sqrt(Ps - P_L).
    m = cfg.model
    p_l = (3000.0 + m.spring_n_per_m * 0.0375) / m.piston_area_m2
    hold = m.rated_current_a * m.leakage_m5_per_n_s * p_l / (m.rated_flow_m3_s * math.sqrt(1.0 - p_l / m.supply_pressure_pa))
    assert hold == pytest.approx(2.04e-3, abs=0.01e-3)             # above the old 2 mA "freeze" current
    late = t >= 2.0
    assert np.mean(u[late]) == pytest.approx(hold, rel=0.1)
    assert np.ptp(x[late]) < 0.25e-3               # held (the PID's integral still creeps 0.35 mm/s)


# --- row 2: a valve null bias of 2.5-3 mA is no frozen encoder -------------------------------

@pytest.mark.parametrize("bias_ma", [2.5, 3.0])
@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_a_valve_out_of_adjustment_is_held_without_a_fault(tmp_path, controller, bias_ma):
    run = run_hil(pinned(valve_null_bias_ma=bias_ma), scenario(tmp_path, HOLD, WATER), controller)
    assert run.result.fault is None and run.runaway is None, run.summary()["fault"]
    t, u, x = columns(run, "t_s", "u_a", "x_true_m")
    late = t >= 1.5
    # the current that centres the spool is -bias: the controllers find it and the piston stands
    assert np.mean(u[late]) == pytest.approx(-bias_ma * 1e-3, abs=0.3e-3)
    assert np.ptp(x[late]) < 0.3e-3


# --- row 3: host stalls judged by the drift they allow ----------------------------------------

class StallingClock:
    """Simulated time whose sleep overshoots by `stall_periods` every `every` sleeps (a host
    without real-time priority)."""

    realtime = False
    spin_s = 0.0
    sleep_overshoot_s = math.nan

    def __init__(self, stall_periods: int, every: int) -> None:
        self.t, self.n, self.stall, self.every = 0.0, 0, stall_periods * DT, every

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> float:
        self.n += 1
        self.t = max(self.t, deadline_s) + (self.stall if self.n % self.every == 0 else 0.0)
        return self.t


def test_five_missed_periods_at_rest_are_ridden_through(tmp_path):
    """`rtctl run --driver loopback` without real-time priority: bursts of 5 missed periods
    every 100 ms while holding (the old count latched an overrun). The held current (~0 mA,
    the rig's null up to 3 mA off) moves the piston at most 46 mm/s: 0.23 mm in 5 ms, within
    the 0.5 mm budget."""
    run = run_hil(pinned(), scenario(tmp_path, HOLD, WATER, duration_s=4.0), "pid", clock=StallingClock(5, 100))
    assert run.result.overruns >= 150 and run.result.fault is None, run.result.fault


def test_five_missed_periods_at_full_current_are_an_overrun(tmp_path):
    """The same stalls during a fast move (a raw 35 mm step): the first stall of the move holds
    a current that may drive the piston 1.2 mm in those 5 ms, beyond the budget."""
    ref = {"type": "step", "from_mm": 37.5, "to_mm": 72.5, "start_s": 0.45}
    run = run_hil(pinned(), scenario(tmp_path, ref, WATER, duration_s=1.0), "pid", clock=StallingClock(5, 100))
    fault = run.result.fault
    assert fault is not None and fault.code == "overrun" and "budget 0.5 mm" in str(fault), fault
    assert 0.45 < fault.t_s < 0.6                  # the first stall after the step


# --- row 4: a 6 kN load step or impulse is no encoder jump -----------------------------------

@pytest.mark.parametrize("duration", [None, 0.005], ids=["step", "impulse-5ms"])
@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_a_6_kN_load_step_or_impulse_is_no_encoder_jump(tmp_path, controller, duration):
    dist = {"constant_n": 150.0, "step_n": 6000.0, "step_time_s": 0.5, "seed": 11}
    if duration is not None:
        dist["step_duration_s"] = duration
    run = run_hil(pinned(), scenario(tmp_path, HOLD, dist, duration_s=1.0), controller)
    fault = run.result.fault
    assert fault is None or fault.code != "jump", fault
    x, = columns(run, "x_true_m")
    step = np.max(np.abs(np.diff(x)))
    # the oil column gives ~2 dF / K_h = 0.45 mm in one period: beyond the old 0.346 mm, inside
    # the derived 1.44 mm (the set's softest oil, 0.85 of stall)
    assert 0.40e-3 < step < 0.50e-3
    if duration is not None:      # the impulse: the controllers ride it out (an SMC may hand over)
        assert fault is None and run.final_state == "stopping"


# --- row 5: a valve-limited move is no runaway, for the primary and the fallback -------------

def low_corner(cfg, sc):
    from types import MappingProxyType

    from rtctl.studies.uncertainty import PARAMETERS, Variant, World, apply_variant

    world = World(cfg.plant, cfg.encoder, sc.disturbance)
    values = {}
    for r in cfg.uncertainty.ranges:
        values[r.name] = r.low * PARAMETERS[r.name].get(world) if r.kind == "factor" else r.low
    return apply_variant(cfg, sc, Variant(0, MappingProxyType(values), MappingProxyType({})))


def zigzag(tmp_path, transition_s: float, legs_s: float):
    times = [0.0] + [round(transition_s + 0.01 + i * legs_s, 6) for i in range(6)]
    positions = [2.5] + [72.5 if i % 2 == 0 else 2.5 for i in range(6)]
    ref = {"type": "setpoints", "times_s": times, "positions_mm": positions, "transition_s": transition_s}
    return scenario(tmp_path, ref, WATER, duration_s=times[-1] + 1.5, x0_mm=2.5, name="zigzag")


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_the_low_corner_on_a_full_stroke_zigzag_is_no_runaway(tmp_path, controller):
    """Flow x0.6 and supply x0.9 make the valve ~89 mm/s; the zig-zag asks 153 mm/s. The SMCs
    saturate the valve on every move; the PID, its loop gain cut by the same valve, follows
    slower than the tracking bound's lag assumes (up to 19 mA towards the reference). Either
    way the piston moves towards the reference as fast as that valve makes of the current."""
    from rtctl.runtime.runaway import RunawayMonitor

    cfg, sc = low_corner(pinned(), zigzag(tmp_path, 1.0, 1.5))
    run = run_hil(cfg, sc, controller)
    assert run.runaway is None and run.result.fault is None, run.runaway
    t, r, y, u = columns(run, "t_s", "x_ref_m", "y_meas_m", "u_a")
    if controller == "pid":
        # the tracking bound alone (no valve-limited moves) declares this run a runaway
        mon = RunawayMonitor(cfg.safety, DT)
        assert any(mon.check(r[k], y[k], None, t[k]) for k in range(len(t)))
    else:
        assert np.mean(np.abs(u) >= cfg.limits.current_limit_a - 1e-9) > 0.3   # saturated


def test_the_fallback_is_no_runaway_when_the_valve_limits_it(tmp_path):
    """Faster moves (0.3 s) reversing as the piston arrives: S/D-Ob's observer really does
    lose the measurement at the low corner (its innovation goes non-finite) and the PID takes
    over; the PID, saturated towards the reference on the slow valve, is then no runaway."""
    cfg, sc = low_corner(pinned(), zigzag(tmp_path, 0.3, 0.8))
    run = run_hil(cfg, sc, "smc-sdob")
    assert run.runaway is not None and run.runaway["controller"] == "smc-sdob"
    assert run.fallback_active and run.result.fault is None, run.result.fault


# --- the envelope's shipped scenarios ----------------------------------------------------------

ENVELOPE_SCENARIOS = ("zigzag", "sine-1hz", "sine-2hz", "chirp", "load-step", "load-impulse")


@pytest.mark.parametrize("name", ENVELOPE_SCENARIOS)
def test_the_envelope_scenarios_stay_in_it_and_trip_nothing(name):
    from conftest import shipped_config
    from rtctl.reference import RefSample
    from rtctl.reference.scenario import make_reference

    cfg = shipped_config()
    env, sc = cfg.envelope, load_scenario(name, cfg.plant.stroke_m)
    ref, r = make_reference(sc.reference, DT), RefSample()
    speeds = []
    for k in range(round(sc.duration_s / DT)):
        ref.sample(k * DT, r)
        speeds.append(abs(r.v_m_s))
    assert max(speeds) <= env.command_speed_m_s
    for key in ("frequency_hz", "f0_hz", "f1_hz"):
        assert sc.reference.get(key, 0.0) <= env.command_frequency_hz
    d = sc.disturbance
    stall = cfg.model.piston_area_m2 * cfg.model.supply_pressure_pa
    assert abs(d.step_n) <= env.load_step_share * stall
    assert max(abs(d.constant_n), abs(d.constant_n + d.step_n) if math.isinf(d.step_duration_s) else 0.0) \
        <= env.load_share * stall
    for controller in CONTROLLER_NAMES:
        s = run_hil(cfg, sc, controller).summary()
        assert s["fault"] is None and s["soft_limit_contacts"] == 0 and s["end_stop_hits"] == 0, (controller, s["fault"])
        if name != "load-impulse":    # 6 kN in 5 ms: the SMCs' observers may hand over to the PID
            assert s["runaway"] is None, (controller, s["runaway"])
