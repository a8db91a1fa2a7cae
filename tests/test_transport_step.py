"""The step over the real transports, in real time, against the virtual DSP: the same controller
results as the loopback run, within what the transport delay explains.

The margins are the design's allowance for the nominal delay (a command reaches the plant up
to one host period + the link's round trip later than in the lockstep loopback run) plus
what the jitter measured in the run itself explains: the spread of the feedback's age (host
slot time minus the DSP's sample time: the DSP's and the link's jitter) plus the host's
largest wake-up latency (the command's own lateness). A time metric moves by at most that
extra delay at each of its two ends (the 90 % and 98 % crossings also by the position
offset the steady-state bound allows over the response's slope at that crossing: ~70 ms at
98 % on the PID's slow tail, ~3 ms on the SMC's move); the steady-state error, where the response still
drifts at the end (the PID), by that drift rate times it; the tracking error by at most the
reference's peak speed times it. On a loaded machine the margins widen by what was measured, on a quiet one
they stay tight, and no run is repeated.

The loop runs as the shipped service runs the daemon: its process settings
(rtctl.runtime.rt_os.loop_thread with the `daemon:` defaults) and SCHED_FIFO (`daemon.
sched_fifo_priority`, which configs/rtctl.service grants CAP_SYS_NICE for), and the virtual
DSP stands in for a board with a processor of its own, so it runs SCHED_FIFO too; where the
test may not raise priorities it runs without (the margins then take what the load cost).
Without the process settings, in this process the collector ran collections of the test
session's heap mid-run (20 in a 1.5 s slcan run, the longest 10 ms quiet and 70 ms loaded,
triggered by the CAN backend's per-frame allocations), and a helper thread (the DSP's output
reader, the virtual DSP in the virtual-CAN test) may hold the interpreter lock for Python's
default 5 ms switch interval; a quiet machine saw 15-25 % missed deadlines and the tests
skipped. Over slcan, python-can read the pty a byte per system call (~0.5 ms a cycle); the
CAN driver now reads it in chunks (rtctl.drivers.backends.can_driver.ChunkedPort)."""

from __future__ import annotations

import os
import threading
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, build_controller
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.drivers.registry import make_driver
from rtctl.hil.dsp import cli as vdsp
from rtctl.core.params import DisturbanceParams
from rtctl.studies import metrics
from rtctl.runtime import rt_os
from rtctl.runtime.clock import MonotonicClock, SimClock
from rtctl.config import load_config
from rtctl.runtime.hooks import finite_position
from rtctl.runtime.loop import ControlLoop
from rtctl.reference import MinSnapStep
from rtctl.telemetry.records import ArrayRecorder
from support.dsp import DspProcess

RATE_HZ = 1000.0          # host loop; the DSP steps its plant and sends feedback at this rate too
X0, X1, T_STEP, T_MOVE, DURATION = 0.03, 0.05, 0.2, 0.5, 1.5
FORCE_N = 150.0
FINAL_WINDOW_S = 0.4      # the steady state: the mean error over the run's last 0.4 s
# SCHED_FIFO priorities of the loop's thread and of the virtual DSP's loop (below the loop's:
# on a real rig the DSP has its own CPU, here it must not preempt the host it serves).
LOOP_FIFO_PRIORITY, DSP_FIFO_PRIORITY = 50, 49
# Peak speed of the min-snap move (35/16 x distance / duration).
V_PEAK_M_S = 35.0 / 16.0 * (X1 - X0) / T_MOVE


class FeedbackAge:
    """A feedback check that never objects and notes the age of each sample: loop slot time
    minus the device time of the sample (their clocks differ by a constant)."""

    def __init__(self) -> None:
        self.lo = float("inf")
        self.hi = float("-inf")

    def __call__(self, fb, t_s: float, u_last_a: float) -> None:
        age = t_s - fb.device_time_s
        self.lo = min(self.lo, age)
        self.hi = max(self.hi, age)
        return None

    @property
    def spread_s(self) -> float:
        return self.hi - self.lo if self.hi >= self.lo else 0.0


@pytest.fixture(scope="module")
def cfg_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rt") / "rt.yaml"
    path.write_text(yaml.safe_dump({"extends": str(CONFIGS / "testbed.yaml"), "loop": {"rate_hz": RATE_HZ}}))
    return path


def _run(cfg, driver, controller: str, clock) -> dict:
    period = 1.0 / RATE_HZ
    ctl = build_controller(controller, cfg, period)
    rec = ArrayRecorder(int(DURATION * RATE_HZ) + 1, ctl.term_names)
    age = FeedbackAge()
    loop = ControlLoop(driver, ctl, MinSnapStep(X0, X1, T_STEP, T_MOVE), clock, period_s=period,
                       limits=cfg.limits, recorder=rec, checks=(age, finite_position))
    if clock.realtime:
        from rtctl.config import DaemonConfig

        daemon = DaemonConfig()
        rt = replace(daemon.rt, sched_fifo_priority=LOOP_FIFO_PRIORITY)
        with rt_os.loop_thread(rt, daemon.gil_switch_interval_s):
            res = loop.run(DURATION)
    else:
        res = loop.run(DURATION)
    assert res.fault is None, res.fault
    t, y, r, u = (rec.column(c) for c in ("t_s", "y_meas_m", "x_ref_m", "u_a"))
    m = metrics.report(metrics.step_metrics(t, y, r, u, t_step_s=T_STEP, y0_m=X0, target_m=X1,
                                            resolution_m=cfg.encoder.resolution_m, final_window_s=FINAL_WINDOW_S))
    # the response's slope at its 90 % and 98 % crossings, over +-25 ms (a few encoder counts),
    # and over the final window (the steady state's drift: the PID has not settled at the end)
    if m["time_to_98_s"] is not None:
        m["slope_98_m_s"] = _slope_at(t, y, T_STEP + m["time_to_98_s"])
    past_90 = (t >= T_STEP) & ((y - X0) / (X1 - X0) >= 0.9)
    if past_90.any():
        m["slope_90_m_s"] = _slope_at(t, y, float(t[np.argmax(past_90)]))
    tail = t >= t[-1] - FINAL_WINDOW_S
    m["slope_final_m_s"] = float(abs(np.polyfit(t[tail], y[tail], 1)[0]))
    m["overruns"] = res.overruns
    m["cycles"] = res.cycles
    lat_max_s = loop.latency.summary_us()["max"] * 1e-6 if clock.realtime else 0.0
    m["jitter_s"] = (age.spread_s if clock.realtime else 0.0) + lat_max_s
    return m


def _slope_at(t: np.ndarray, y: np.ndarray, t_s: float) -> float:
    """|dy/dt| (m/s) about `t_s`, over +-25 ms."""
    y_pair = np.interp([t_s - 0.025, t_s + 0.025], t, y)
    return float(abs(y_pair[1] - y_pair[0]) / 0.05)


def _loopback(cfg, controller: str) -> dict:
    drv = LoopbackDriver(cfg.plant, cfg.encoder, 1.0 / RATE_HZ, DisturbanceParams(constant_n=FORCE_N), X0)
    drv.open()
    return _run(cfg, drv, controller, SimClock())


def _dsp_realtime(tid: int) -> None:
    """The virtual DSP's loop (a process or a thread id) SCHED_FIFO, where this test may."""
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(DSP_FIFO_PRIORITY))
    except (PermissionError, OSError):
        pass   # the loop then judges with the jitter that cost


def _dsp_args(cfg_path: Path, transport: str) -> list[str]:
    return ["--config", str(cfg_path), "--transport", transport, "--port", "pty", "--initial-position-mm", str(X0 * 1e3),
            "--force-n", str(FORCE_N), "--watchdog-ms", "500"]


def _same_results(rt: dict, lb: dict) -> None:
    """See the module's docstring: nominal allowance + the jitter measured in this run. The
    promise holds for a loop that keeps its rate: one that missed more deadlines than the
    daemon counts as healthy (`daemon.watchdog_max_miss_fraction`, at which systemd's
    watchdog stops being fed) was starved by the host, and the run cannot judge tracking."""
    from rtctl.config import DaemonConfig

    j = rt["jitter_s"]
    missed = rt["overruns"] / (rt["overruns"] + rt["cycles"])
    why = f"(measured jitter {j * 1e3:.1f} ms, {rt['overruns']} overruns, {missed:.1%} of the deadlines missed)"
    print(f"transport step: {why}")
    if missed > DaemonConfig().watchdog_max_miss_fraction:
        others = sorted(t.name for t in threading.enumerate() if t is not threading.current_thread())
        pytest.skip(f"the host starved the loop, its promise cannot be judged {why}; "
                    f"this process's other threads: {others or 'none'}")
    # (the 0-100 % rise time is ill-conditioned at the end of a min-snap move, where one encoder
    # count takes tens of ms: compare the 10-90 % rise and the time to 98 % instead)
    # A position offset within the steady-state bound below moves the 90 % and 98 % crossings by
    # that offset over the response's slope there: little on a steep move, tens of ms on the
    # PID's slow approach.
    offset_m = (0.25 * lb["steady_state_error_mm"] + 0.05) * 1e-3
    rise_tol = 0.01 + 2 * j + offset_m / max(lb["slope_90_m_s"], 1e-6)
    assert rt["rise_time_10_90_s"] == pytest.approx(lb["rise_time_10_90_s"], abs=rise_tol), why
    t98_tol = 0.02 + 2 * j + offset_m / max(lb["slope_98_m_s"], 1e-6)
    assert rt["time_to_98_s"] == pytest.approx(lb["time_to_98_s"], abs=t98_tol), why
    # (an unsettled tail drifts: the extra delay at its two ends moves its mean by the drift rate)
    drift_mm = lb["slope_final_m_s"] * 2 * j * 1e3
    assert rt["steady_state_error_mm"] < 1.25 * lb["steady_state_error_mm"] + 0.05 + drift_mm, why
    assert rt["max_abs_error_mm"] < (max(2.0 * lb["max_abs_error_mm"], lb["max_abs_error_mm"] + 0.3)
                                     + V_PEAK_M_S * j * 1e3), why


def _compare(run_once, cfg, controller: str) -> None:
    """Real-time run vs loopback, once: a run is judged with the margins its own jitter gives."""
    _same_results(run_once(), _loopback(cfg, controller))


@pytest.mark.parametrize("controller", ["pid", "smc-sdob"])
def test_serial_step_matches_loopback(cfg_path, controller):
    cfg = load_config(cfg_path)

    def once() -> dict:
        with DspProcess(*_dsp_args(cfg_path, "serial")) as dsp:
            _dsp_realtime(dsp.proc.pid)
            with make_driver("serial", port=dsp.port) as drv:
                return _run(cfg, drv, controller, MonotonicClock())
    _compare(once, cfg, controller)


@pytest.mark.parametrize("controller", ["pid", "smc-sdob"])
def test_slcan_step_matches_loopback(cfg_path, controller):
    cfg = load_config(cfg_path)

    def once() -> dict:
        with DspProcess(*_dsp_args(cfg_path, "slcan")) as dsp:
            _dsp_realtime(dsp.proc.pid)
            with make_driver("can", interface="slcan", channel=dsp.port, bitrate=1000000,
                             bus_sleep_after_open=0) as drv:
                return _run(cfg, drv, controller, MonotonicClock())
    _compare(once, cfg, controller)


def test_virtual_can_step_matches_loopback(cfg_path):
    cfg = load_config(cfg_path)

    def once() -> dict:
        link = vdsp.CanLink("virtual", "rtctl-step", None, 1)
        core = vdsp.DspCore(cfg.plant, cfg.encoder,
                            vdsp.DspSettings(node_id=1, watchdog_s=0.5, x0_m=X0, feedback_rate_hz=RATE_HZ),
                            link.send, disturbance=DisturbanceParams(constant_n=FORCE_N))
        stop = threading.Event()
        th = threading.Thread(target=vdsp.run, args=(core, link, stop), daemon=True)
        th.start()
        _dsp_realtime(th.native_id)
        try:
            with make_driver("can", interface="virtual", channel="rtctl-step", node_id=1) as drv:
                return _run(cfg, drv, "smc-sdob", MonotonicClock())
        finally:
            stop.set()
            th.join(5)
            link.close()
    _compare(once, cfg, "smc-sdob")
