"""Runaway supervision (rtctl.runtime.runaway.RunawayMonitor in the supervisor): the bounds, the hand-over
to the fallback controller, the latch when the fallback runs away too, and the done-when runs:
a deliberately wrong model (the model's valve flow gain 2x the plant's) trips the SMCs before
the position error reaches 5 mm and PID then holds the nozzle off the soft limits, in HIL and
through `rtctl run` with the loopback driver; nominal runs never trip.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT, build_controller, run_cli, shipped_config, wait_daemon_running
from rtctl.config import parse_config
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.controllers.base import Controller
from rtctl.reference import RefSample
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.core.schema import ConfigError, load_yaml
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil
from rtctl.telemetry.records import read_csv

DT = 1e-3
# The done-when bound: the runaway must be caught before |r - y| exceeds this.
TRIP_BEFORE_ERROR_M = 5e-3
SMCS = ("smc-sob", "smc-sdob")


def config_data(**sections) -> dict:
    data = copy.deepcopy(dict(load_yaml(CONFIGS / "testbed.yaml")))
    for name, values in sections.items():
        data[name] = dict(data.get(name) or {}, **values)
    return data


def wrong_model(factor: float = 2.0) -> dict:
    """The shipped config with the controllers' valve flow gain `factor` x the plant's, and the
    SMC observers without their input-gain schedule (`observer.input_gain_error: 0`): the
    shipped schedule rides out a flow-gain error of 0.5-6 x, so without removing it a 2 x
    model error does not run away and there is nothing to supervise."""
    data = config_data()
    data["model"] = {"rated_flow_l_min": factor * data["plant"]["rated_flow_l_min"]}
    for name in ("smc-sob", "smc-sdob"):
        data["controllers"][name]["observer"]["input_gain_error"] = 0.0
    return data


def monitor(**safety) -> RunawayMonitor:
    return RunawayMonitor(parse_config(config_data(safety=safety), "t.yaml").safety, DT)


# --- the bounds -----------------------------------------------------------------------------

def test_tracking_error_trips_after_the_hold_time_and_a_break_restarts_it():
    m = monitor(runaway_error_floor_mm=5.0, runaway_error_lag_factor=2.0, runaway_error_ms=10.0)
    r = 0.03
    # holding still (no reference travel): the bound is the floor
    assert m.check(r, r - 4.9e-3, None, 0.0) == m.OK
    for k in range(10):   # 10 ms above the floor: the 11th sample (10 ms after the first) trips
        assert m.check(r, r - 5.1e-3, None, (k + 1) * DT) == m.OK
    assert m.check(r, r - 5.1e-3, None, 11 * DT) == m.TRACKING
    assert "tracking error 5.1 mm above 5 mm for 10 ms" in m.describe(m.code)
    m.reset()
    for k in range(9):
        assert m.check(r, r - 6e-3, None, k * DT) == m.OK
    assert m.check(r, r, None, 9 * DT) == m.OK           # one sample back inside ...
    for k in range(10, 20):                              # ... restarts the hold time
        assert m.check(r, r - 6e-3, None, k * DT) == m.OK


def test_tracking_bound_grows_with_the_reference_travel():
    """After a raw step of D the bound is floor + factor * D e^(-t/lag): a lagging follower passes."""
    m = monitor(runaway_error_floor_mm=5.0, runaway_error_lag_ms=250.0, runaway_error_lag_factor=2.0,
                runaway_error_ms=10.0)
    m.check(0.0, 0.0, None, 0.0)
    d = 0.0375
    lag_k = 1.0 - math.exp(-DT / 0.25)
    for k in range(1, 200):
        # a first-order follower with the lag's time constant: its error is |r - r_lag|
        y = d * (1.0 - (1.0 - lag_k) ** k)
        assert m.check(d, y, None, k * DT) == m.OK
    m.reset()
    m.check(0.0, 0.0, None, 0.0)
    codes = [m.check(d, 0.0, None, k * DT) for k in range(1, 400)]   # a follower that never moves
    assert m.TRACKING in codes


def test_innovation_bound_only_for_controllers_that_declare_one():
    m = monitor(runaway_innovation_mm=0.5, runaway_innovation_ms=5.0)
    assert all(m.check(0.03, 0.03, None, k * DT) == m.OK for k in range(100))
    codes = [m.check(0.03, 0.03, 0.6e-3, k * DT) for k in range(6)]   # above from t = 0 on
    assert codes[:5] == [m.OK] * 5 and codes[5] == m.INNOVATION       # held 5 ms at t = 5 ms
    assert "innovation |y - x1^| 0.6 mm above 0.5 mm for 5 ms" in m.describe(m.code)


def test_the_controllers_declare_their_innovation():
    cfg = shipped_config()
    assert build_controller("pid", cfg, DT).innovation_m() is None
    for name in SMCS:
        ctl = build_controller(name, cfg, DT)
        ref = RefSample(x_m=0.03)
        ctl.reset(ref, 0.03, 0.0)
        ctl.update(ref, 0.0301, 0.0, DT)
        inn = ctl.innovation_m()
        assert isinstance(inn, float) and inn == pytest.approx(0.0301 - ctl.obs.x1)


@pytest.mark.parametrize("key, value, message", [
    ("runaway_error_floor_mm", 0.0, "must be >"),
    ("runaway_error_floor_mm", "x", "must be a number"),
    ("runaway_error_lag_ms", -1.0, "must be >="),
    ("runaway_error_lag_factor", 1000.0, "must be <="),
    ("runaway_error_ms", 0.0, "must be >"),
    ("runaway_innovation_mm", float("nan"), "must be finite"),
    ("runaway_innovation_ms", 0.0, "must be >"),
])
def test_bad_runaway_keys_are_one_line_errors(tmp_path, key, value, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(config_data(safety={key: value})))
    proc = run_cli("check-config", str(path))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"safety.{key}" in proc.stderr and message in proc.stderr


def test_a_missing_runaway_key_is_named(tmp_path):
    data = config_data()
    del data["safety"]["runaway_innovation_mm"]
    with pytest.raises(ConfigError, match="safety.runaway_innovation_mm"):
        parse_config(data, "bad.yaml").safety


# --- in the loop: hand-over and latch -----------------------------------------------------------

class Stuck(Controller):
    """A controller that has run away: full current towards the far end, whatever it sees."""

    name = "smc-sob"   # poses as an SMC (the loop's ctl_id); declares a growing innovation

    def __init__(self) -> None:
        self.n = 0

    def reset(self, ref, y_m, u_a):
        self.n = 0

    def update(self, ref, y_m, u_last_a, dt_s):
        self.n += 1
        return 0.02

    def innovation_m(self):
        # 10 mm from cycle 5 on: trips 5 ms later, before the full current it holds shows as a
        # departure (after the spool lag, ~14 ms)
        return 0.01 if self.n > 5 else 0.0


def _hil_with(monkeypatch, ctl_factory, fallback: str | None, scenario: str = "disturbance-step"):
    """run_hil of "smc-sob" built as `ctl_factory()`, with `fallback` as daemon.fallback_controller."""
    import rtctl.studies.hil_run as session

    cfg = parse_config(config_data(daemon={"fallback_controller": fallback or "none"}), "t.yaml")
    real = session.make_controller
    monkeypatch.setattr(session, "make_controller",
                        lambda name, *args: ctl_factory() if name == "smc-sob" else real(name, *args))
    return run_hil(cfg, load_scenario(scenario), "smc-sob", duration_s=1.5)


def test_a_runaway_hands_over_to_the_fallback_and_logs_the_cause(monkeypatch):
    run = _hil_with(monkeypatch, Stuck, "pid")
    s = run.summary()
    assert s["fault"] is None and s["final_state"] == "stopping"   # ran to the end
    rw = s["runaway"]
    assert rw["controller"] == "smc-sob" and "innovation" in rw["cause"] and rw["cycle"] == 10
    assert rw["t_s"] == pytest.approx(rw["cycle"] * DT)
    assert s["fallback_active"] and s["fallback"]["controller"] == "pid"
    ev = [e for e in run.events if e.kind == "fallback"]
    assert len(ev) == 1 and ev[0].cycle == rw["cycle"] and "replaced by pid" in ev[0].message
    # the valve left the runaway's current in a ramp within the slew limit, then PID held
    u = run.recorder.column("u_a")
    k = rw["cycle"]
    slew = shipped_config().safety.current_slew_a_per_s * DT
    assert np.all(np.abs(np.diff(u[k - 1:k + 5])) <= slew + 1e-12)
    e = np.abs(run.recorder.column("x_ref_m") - run.recorder.column("y_meas_m"))
    assert e[-1] < 1e-3 and s["soft_limit_contacts"] == 0


def test_without_a_fallback_the_runaway_latches_and_the_valve_goes_safe(monkeypatch):
    run = _hil_with(monkeypatch, Stuck, None)
    s = run.summary()
    assert s["runaway"]["cycle"] == 10 and not s["fallback_active"]
    assert s["fault"].startswith("runaway: innovation of smc-sob") and s["final_state"] == "fault"
    u = run.recorder.column("u_a")
    assert np.all(u[26:] == shipped_config().limits.safe_current_a)


class StuckPid(Stuck):
    name = "pid"

    def innovation_m(self):
        return None


def test_a_runaway_of_the_fallback_latches(monkeypatch):
    """The fallback (PID) is the one that runs away: no other fallback, the fault latches. Its
    full current drives the piston away from the reference at the valve's speed: a departure,
    within the spool lag and a few mm (the tracking bound would take its hold time)."""
    run = _hil_with(monkeypatch, StuckPid, "pid")
    s = run.summary()
    assert "runaway: departure of pid" in s["fault"] and s["final_state"] == "fault"
    assert s["runaway"]["cycle"] < 30
    assert "the fallback itself" in s["fault"] and s["runaway"]["controller"] == "pid"


def test_when_the_fallback_runs_away_too_the_fault_latches(monkeypatch):
    """smc-sob runs away (innovation) and PID takes over, then PID runs away as well (a stuck
    valve, say): the fault latches on PID's departure and the valve goes safe; the first
    runaway stays the SMC's."""
    import rtctl.studies.hil_run as session

    cfg = parse_config(config_data(), "t.yaml")
    real = session.make_controller

    def build(name, *args):
        return Stuck() if name == "smc-sob" else StuckPid() if name == "pid" else real(name, *args)

    monkeypatch.setattr(session, "make_controller", build)
    run = run_hil(cfg, load_scenario("disturbance-step"), "smc-sob", duration_s=1.5)
    s = run.summary()
    assert s["runaway"]["controller"] == "smc-sob" and s["runaway"]["cycle"] == 10
    assert s["fault"].startswith("runaway: departure of pid") and s["final_state"] == "fault"
    assert not s["fallback_active"] and s["fallback"]["controller"] == "pid"
    assert [e.kind for e in run.events if e.kind in ("fallback", "fault")] == ["fallback", "fault"]
    k = next(e.cycle for e in run.events if e.kind == "fault")
    assert np.all(run.recorder.column("u_a")[k + 1:] == cfg.limits.safe_current_a)


# --- the done-when runs -------------------------------------------------------------------------

@pytest.mark.parametrize("controller", SMCS)
def test_wrong_model_trips_before_5_mm_and_pid_holds_hil_cli(tmp_path, controller):
    path = tmp_path / "wrong.yaml"
    path.write_text(yaml.safe_dump(wrong_model(2.0)))
    log = tmp_path / "run.csv"
    proc = run_cli("hil", "--config", str(path), "--controller", controller, "--scenario", "step",
                   "--json", "--log", str(log))
    assert proc.returncode == 0, proc.stderr
    assert "runaway at cycle" in proc.stderr and "pid took over" in proc.stderr
    s = json.loads(proc.stdout)
    header, rows = read_csv(log)
    col = {h: rows[:, i] for i, h in enumerate(header)}
    k = s["runaway"]["cycle"]
    assert np.max(np.abs(col["x_ref_mm"][: k + 1] - col["y_meas_mm"][: k + 1])) < TRIP_BEFORE_ERROR_M * 1e3
    assert s["fault"] is None and s["fallback_active"] and s["soft_limit_contacts"] == 0
    assert s["end_stop_hits"] == 0
    # PID holds the target at the end of the run
    assert abs(col["y_meas_mm"][-1] - col["x_ref_mm"][-1]) < 5.0


@pytest.mark.parametrize("factor", [2.0, 0.5])
@pytest.mark.parametrize("controller", SMCS)
def test_a_model_valve_gain_off_by_2x_either_way_trips_before_5_mm(controller, factor):
    """The model's valve flow gain 2x or 0.5x the plant's: the SMC is caught on the shaped step
    (|r - y| ~ 1 mm at the trip) and PID completes it off the soft limits."""
    cfg = parse_config(wrong_model(factor), "wrong.yaml")
    run = run_hil(cfg, load_scenario("step"), controller)
    s = run.summary()
    k = s["runaway"]["cycle"]
    e = np.abs(run.recorder.column("x_ref_m") - run.recorder.column("y_meas_m"))
    assert e[: k + 1].max() < TRIP_BEFORE_ERROR_M
    assert s["fault"] is None and s["fallback_active"] and s["soft_limit_contacts"] == 0
    assert s["end_stop_hits"] == 0 and e[-1] < 5e-3


@pytest.mark.parametrize("controller", SMCS)
def test_wrong_model_on_the_tracking_run_trips_before_5_mm(controller):
    """The sine runs to 2.5 mm, 1 mm off the soft zone, where the PID alone comes within 0.5 mm
    of it: the soft limits are not judged here, the trip and the hand-over are."""
    cfg = parse_config(wrong_model(2.0), "wrong.yaml")
    run = run_hil(cfg, load_scenario("tracking"), controller)
    s = run.summary()
    k = s["runaway"]["cycle"]
    e = np.abs(run.recorder.column("x_ref_m") - run.recorder.column("y_meas_m"))
    assert e[: k + 1].max() < TRIP_BEFORE_ERROR_M
    assert s["fault"] is None and s["fallback_active"] and s["end_stop_hits"] == 0


@pytest.mark.parametrize("controller", SMCS)
def test_wrong_model_on_the_raw_step_hands_over_and_pid_reaches_the_target(controller):
    """On the raw step the error is the whole step from the first sample on; the fallback PID
    starts with an empty integrator and reaches the target off the soft limits."""
    cfg = parse_config(wrong_model(2.0), "wrong.yaml")
    run = run_hil(cfg, load_scenario("step-raw"), controller)
    s = run.summary()
    assert s["runaway"] is not None and s["fault"] is None and s["fallback_active"]
    assert s["soft_limit_contacts"] == 0 and s["end_stop_hits"] == 0
    e = np.abs(run.recorder.column("x_ref_m") - run.recorder.column("y_meas_m"))
    assert e[-1] < 5e-3


NOMINAL_SCENARIOS = ("step", "tracking", "disturbance-step")


@pytest.mark.parametrize("noise_mm", [0.0, 0.02])
@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_nominal_runs_never_trip(controller, noise_mm):
    cfg = parse_config(config_data(encoder={"noise_std_mm": noise_mm}), "nominal.yaml")
    for scenario in NOMINAL_SCENARIOS:
        s = run_hil(cfg, load_scenario(scenario), controller).summary()
        assert s["runaway"] is None and not s["fallback_active"] and s["fault"] is None, (scenario, s["runaway"])
        assert s["soft_limit_contacts"] == 0


# --- through the daemon (`rtctl run`, loopback driver, real time) --------------------------------

def _wait_running(sock: Path, proc: subprocess.Popen) -> dict:
    return wait_daemon_running(sock, proc)


@pytest.mark.parametrize("controller", SMCS)
def test_wrong_model_trips_in_the_daemon_and_pid_holds(tmp_path, controller):
    """`rtctl run --controller smc-...` with the wrong model: a move to a set-point trips the
    runaway supervision; `rtctl ctl status` shows the fallback and its cause, the telemetry
    log the cause from the trip on, and PID holds the set-point off the soft limits.
    The envelope's host stall is a minute (the overrun check rides through it; tests/test_daemon.py
    raises it too): a loaded shared machine stalls a process for 100+ ms now and then, and this
    test is about the runaway (the overrun check has its own tests)."""
    from rtctl.daemon.control_socket import request

    data = wrong_model(2.0)
    data["envelope"]["host_stall_ms"] = 60_000.0
    path = tmp_path / "wrong.yaml"
    path.write_text(yaml.safe_dump(data))
    sock, log = tmp_path / "c.sock", tmp_path / "run.csv"
    target_mm = 56.25
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(path), "--controller",
                             controller, "--socket", str(sock), "--log", str(log), "--duration-s", "30"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        _wait_running(sock, proc)
        assert request(str(sock), {"cmd": "reference", "position_mm": target_mm}, timeout_s=5.0)["ok"]
        time.sleep(4.0)   # the move takes ~0.8 s at 50 mm/s; then PID settles
        st = request(str(sock), {"cmd": "status"}, timeout_s=5.0)
        request(str(sock), {"cmd": "stop"}, timeout_s=5.0)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = proc.stderr.read()
    assert st["state"] == "running" and st["fault"] is None and st["controller"] == "pid", (st["faults"], stderr[-2000:])
    fb = st["fallback"]
    assert fb["controller"] == "pid" and f"runaway: innovation of {controller}" in fb["cause"]
    assert st["runaway"]["controller"] == controller and st["runaway"]["cycle"] == fb["cycle"]
    assert abs(st["position_mm"] - target_mm) < 5.0
    assert "fallback at t=" in stderr and "replaced by pid" in stderr
    header, rows = read_csv(log)
    col = {h: rows[:, i] for i, h in enumerate(header)}
    k = fb["cycle"]
    assert col["ctl_id"][k - 1] == CONTROLLER_NAMES.index(controller) and col["ctl_id"][k] == 0
    assert (col["runaway_id"][:k] == 0).all() and (col["runaway_id"][k:-1] == 2).all()
    e = np.abs(col["x_ref_mm"] - col["y_meas_mm"])
    assert e[: k + 1].max() < TRIP_BEFORE_ERROR_M * 1e3
    soft = parse_config(data, "wrong.yaml").safety
    y = col["y_meas_mm"]
    assert y.min() > soft.soft_stroke_min_m * 1e3 and y.max() < soft.soft_stroke_max_m * 1e3
