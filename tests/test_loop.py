"""The fixed-rate loop: lockstep determinism, overrun skip-ahead, faults to the safe current."""

from __future__ import annotations

import math

import numpy as np

from conftest import build_controller, shipped_config
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.runtime.clock import SimClock
from rtctl.runtime.loop import ControlLoop
from rtctl.reference import MinSnapStep
from rtctl.telemetry.records import ArrayRecorder

DT = 1e-3


class SlowCycles(SimClock):
    """Simulated time in which chosen cycles take `cost_s` of compute (the clock moves on read)."""

    def __init__(self, slow: dict[int, float]) -> None:
        super().__init__()
        self.slow = slow
        self.calls = 0

    def now(self) -> float:
        cost = self.slow.get(self.calls, 0.0)
        self.calls += 1
        self._t += cost
        return self._t


def _loop(clock, controller="pid", recorder=None):
    cfg = shipped_config()
    drv = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, 0.02)
    drv.open()
    ctl = build_controller(controller, cfg, DT)
    ref = MinSnapStep(0.02, 0.03, 0.05, 0.2)
    return ControlLoop(drv, ctl, ref, clock, period_s=DT, limits=cfg.limits, recorder=recorder), drv


def test_lockstep_runs_are_identical():
    runs = []
    for _ in range(2):
        rec = ArrayRecorder(1000, ("pid_p", "pid_i", "pid_d"))
        loop, _ = _loop(SimClock(), recorder=rec)
        res = loop.run(1.0)
        assert res.cycles == 1000 and res.overruns == 0 and res.fault is None
        runs.append(rec.rows().copy())
    assert np.array_equal(runs[0], runs[1])
    assert abs(runs[0][-1, 3] - 0.03) < 2e-3  # tracked the step


def test_overrun_is_counted_and_skipped_not_caught_up():
    # now() is called once per cycle after the write; cycle 10 takes 3.5 periods.
    clock = SlowCycles({11: 3.5 * DT})
    rec = ArrayRecorder(200, ("pid_p", "pid_i", "pid_d"))
    loop, _ = _loop(clock, recorder=rec)
    res = loop.run(0.1)
    assert res.overruns == 3
    assert res.cycles == 100 - 3
    t = rec.column("t_s")
    gaps = np.diff(t)
    # one gap of 4 periods where the missed slots were skipped, every other gap one period
    assert np.isclose(gaps.max(), 4 * DT) and np.sum(~np.isclose(gaps, DT)) == 1


def test_non_finite_feedback_faults_to_safe_current():
    loop, drv = _loop(SimClock())
    drv.feedback.position_m = math.nan
    res = loop.run(0.1)
    assert res.fault is not None and "no valid encoder position" in str(res.fault) and res.fault.cycle == 0
    assert loop.u_a == shipped_config().limits.safe_current_a


def _step_with(fault: str, controller: str = "smc-sdob", host_stall_s: float | None = None) -> dict:
    import dataclasses

    from rtctl.hil.plant.faults import parse_fault
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.hil_run import run_hil

    cfg = shipped_config()
    if host_stall_s is not None:
        cfg = dataclasses.replace(cfg, envelope=dataclasses.replace(cfg.envelope, host_stall_s=host_stall_s))
    run = run_hil(cfg, load_scenario("step", cfg.plant.stroke_m), controller, faults=[parse_fault(fault)])
    assert run.result.fault is None
    return run.summary()


def test_an_overrun_is_integrated_over_its_real_duration():
    # 4 ms without the host in mid-move: the plant runs on, and the controller's next update
    # integrates the 5 ms since the last sample (stepping one period let S/D-Ob's observer fall
    # behind and throw the nozzle 55 mm). At the shipped budget 4 blind ms in mid-move are an
    # overrun fault (1.1 mm of drift allowed): the envelope here rides through a 5 ms host stall.
    for controller in ("smc-sob", "smc-sdob"):
        out = _step_with("overrun@0.45:0.004", controller, host_stall_s=0.005)
        assert out["overruns"] == 4
        # the reference moved 0.6 mm while the host was away; nothing worse follows
        assert out["max_abs_error_mm"] < 0.7 and out["steady_state_error_mm"] < 0.01


def test_a_repeated_sample_does_not_step_the_controller():
    # Mid-move, two cycles see the same sample again (below the stale limit): the command
    # computed on it stands. Stepping the observers over time the sample does not cover (and
    # again at the next, 3 ms newer, sample) threw the nozzle 2.6-4.5 mm off.
    for controller in ("smc-sob", "smc-sdob"):
        out = _step_with("stale@0.45:0.002", controller)
        # the held reading itself lags the moving reference by ~0.3 mm; nothing worse follows
        assert out["max_abs_error_mm"] < 0.5 and out["steady_state_error_mm"] < 0.01
