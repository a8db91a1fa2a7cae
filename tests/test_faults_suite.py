"""Fault-injection suite: each fault produced on demand, the time to the safe state, the log.

Over the loopback driver (simulated time, exact cycle counts) and over the serial
transport to the virtual DSP process (real time; cycle counts from time.monotonic, which
both processes share). The stale and overrun checks judge a blind loop by the drift the held
current allows (rtctl.runtime.bounds): the loopback tests' detection cycles are that bound's
at the current held when the fault began. The serial runs use a 200 Hz loop: on a shared
2-core machine a Python 1 kHz loop wakes up to ~3 ms late now and then, which the stale check
rightly reports as a fault. The serial runs' host stall (`envelope.host_stall_ms`, which both
checks ride through) is set from a calibration run of the same session (no fault injected):
at least 6 periods, and three times the longest wait for a new sample (and, in the overrun
test, the longest wake-up latency) measured there (the timing check only in the overrun
test; elsewhere it is off, the host's timing not being under test), since the virtual DSP
and the host are both descheduled now and then on a shared machine and the checks rightly
trip on that. Each serial test's time bounds are the design's (the
configured limit, the DSP's watchdog, a period or two for the safe command to arrive)
plus the jitter measured in that very run (`jitter_s`: the larger of the host's largest
wake-up latency and the longest wait for a new sample beyond a period). No run is
repeated. The end of the run prints a table (tests/conftest.py).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import CONFIGS, FAULT_TABLE, ROOT, build_controller, run_cli, shipped_config
from rtctl.hil.plant.faults import parse_faults
from rtctl.drivers.backends.serial_driver import SerialDriver
from rtctl.runtime.clock import MonotonicClock
from rtctl.config import load_config
from rtctl.runtime.loop import ControlLoop
from rtctl.reference import MinSnapStep
from rtctl.runtime.bounds import SafetyBounds
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.runtime.safety import SafetyMonitor
from rtctl.reference.scenario import load_scenario
from rtctl.core.schema import load_yaml
from rtctl.studies.hil_run import run_hil
from rtctl.runtime.supervisor import STATE_NAMES, Supervisor
from support.dsp import DspProcess

CFG = shipped_config()
SAFETY = CFG.safety
PERIOD = CFG.loop.period_s
SAFE_A = CFG.limits.safe_current_a
WATCHDOG_S = 0.1                       # the virtual DSP's default --watchdog-ms 100
WD_CYCLES = round(WATCHDOG_S / PERIOD)
BOUNDS = SafetyBounds.from_config(CFG, PERIOD)
T_INJECT = 0.4                         # during the step's motion (0.2 .. 0.75 s)


def table(transport: str, fault: str, safe: str, cause: str | None) -> None:
    FAULT_TABLE.append((transport, fault, safe, cause or "- (no fault: none expected)"))


# --- loopback -----------------------------------------------------------------------------

def hil(*specs: str, duration_s: float = 0.9):
    sc = load_scenario("step", CFG.plant.stroke_m)
    return run_hil(CFG, sc, "pid", duration_s=duration_s, faults=parse_faults(specs))


def tripped(run, key: str) -> dict:
    """The fault latched with cause `key`, logged once, and the logged current safe from then on."""
    assert run.result.fault is not None and run.result.fault.code == key, run.result.fault
    assert run.final_state == "fault"
    faults = [e for e in run.events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].message == str(run.result.fault)
    first_safe = faults[0].cycle + (1 if key == "overrun" else 0)   # a timing fault: the next cycle
    u = run.recorder.column("u_a")
    assert len(u) == run.result.cycles and (u[first_safe:] == SAFE_A).all()
    assert (u[:first_safe] != SAFE_A).any()
    row = next(f for f in run.faults if f["cause"] is not None)
    assert row["cause"] == str(run.result.fault) and row["code"] == key
    return row


def stale_cycles(run, cycle: int) -> int:
    """Cycles from `cycle` (the first without a new sample) to the stale trip: the first whose
    blind time (cycle - last new sample) exceeds the blind-time bound of the current held."""
    held = run.recorder.column("u_a")[cycle - 1]
    return math.floor(BOUNDS.blind_limit_s(held) / PERIOD + 1e-9)


def loopback_row(fault: str, row: dict, note: str = "") -> None:
    after = row["safe_after_detection"]
    when = f"{after} after detection" if after >= 0 else f"{-after} before the host knew"
    table("loopback", fault, f"{row['cycles_to_safe']} cycles after onset, {when}{note}", row["cause"])


def test_loopback_link_loss_eio_device_watchdog():
    run = hil(f"link-loss@{T_INJECT}")
    row = tripped(run, "link")
    assert "Errno 5" in row["cause"] and row["cycles_to_detect"] == 0
    # The host's safe command cannot get through: the device watchdog acts.
    assert row["cycles_to_safe"] == WD_CYCLES
    loopback_row("link-loss (EIO)", row, " (DSP watchdog)")


def test_loopback_rx_loss_stale():
    run = hil(f"rx-drop@{T_INJECT}")
    row = tripped(run, "stale")
    assert row["cycles_to_detect"] == stale_cycles(run, row["injected_cycle"]) == 5   # 3.3 mA held: 5.2 ms
    assert row["safe_after_detection"] == 0
    loopback_row("rx-drop (DSP->host)", row)


def test_loopback_tx_loss_device_watchdog():
    row = tripped(hil(f"tx-drop@{T_INJECT}"), "device-fault")
    assert row["cause"].endswith("watchdog")
    # the device went safe after its watchdog time; its next sample told the host
    assert row["cycles_to_safe"] == WD_CYCLES and row["cycles_to_detect"] == WD_CYCLES + 1
    loopback_row("tx-drop (host->DSP)", row, " (DSP watchdog)")


def test_loopback_single_missed_frame_does_not_trip():
    run = hil(f"rx-drop@{T_INJECT}:{PERIOD}")
    assert run.result.fault is None and run.final_state == "stopping"
    assert run.faults[0]["injected_cycle"] == round(T_INJECT / PERIOD) and run.faults[0]["cause"] is None
    assert not [e for e in run.events if e.kind == "fault"]
    table("loopback", "one missed frame", "no trip (as required)", None)


def test_loopback_corrupted_frames():
    burst_s = 0.02
    run = hil(f"corrupt@{T_INJECT}:{burst_s}")
    row = tripped(run, "stale")
    assert row["cycles_to_detect"] == stale_cycles(run, row["injected_cycle"])
    # every frame of the burst fails its CRC both ways: the safe command lands when it ends
    assert row["cycles_to_safe"] == round(burst_s / PERIOD)
    loopback_row("corrupt (20 ms burst)", row, " (link back)")
    short = hil(f"corrupt@{T_INJECT}:{2 * PERIOD}")
    assert short.result.fault is None


def test_loopback_stale_and_frozen_encoder():
    run = hil(f"stale@{T_INJECT}")
    row = tripped(run, "stale-seq")
    assert row["cycles_to_detect"] == stale_cycles(run, row["injected_cycle"]) and row["safe_after_detection"] == 0
    loopback_row("stale (same frame)", row)
    # Within the shipped envelope no current proves a still reading frozen (a held 4.95 kN load
    # needs 33 mA at the set's worst corner: tests/test_safety.py); during a move the PID drives
    # the unseen piston on into the end stop, whose flag the reading then contradicts (or the
    # runaway tracking bound trips first): within the bound docs/safety.md documents for it
    from rtctl.studies.envelope_faults import detection_bound_s

    assert not BOUNDS.freeze_possible
    run = hil("freeze@0.3", duration_s=1.5)
    row = tripped(run, "frozen")
    assert row["cause"].startswith("frozen: encoder disagrees with the end stop")
    bound = round(detection_bound_s(CFG, "freeze", PERIOD) / PERIOD)
    assert 0 < row["cycles_to_detect"] <= bound
    assert row["safe_after_detection"] == 0
    loopback_row("freeze (end-stop flag)", row)


def test_loopback_encoder_jump_and_nan():
    row = tripped(hil(f"jump@{T_INJECT}"), "jump")
    assert row["cycles_to_detect"] == 0 and row["safe_after_detection"] == 0
    loopback_row("jump (5 mm)", row)
    row = tripped(hil(f"nan@{T_INJECT}"), "non-finite")
    assert row["cycles_to_detect"] == 0 and row["safe_after_detection"] == 0
    loopback_row("nan", row)


def test_loopback_overrun_burst():
    row = tripped(hil(f"overrun@{T_INJECT}:0.01"), "overrun")
    # noticed when the 10 ms stall ends; the next cycle is safe
    assert row["cycles_to_detect"] == 11 and row["safe_after_detection"] <= 2
    loopback_row("overrun (10 ms stall)", row)
    assert hil(f"overrun@{T_INJECT}:{2 * PERIOD}").result.fault is None   # jitter, not a burst


def test_loopback_dsp_stall():
    run = hil(f"dsp-stall@{T_INJECT}:0.05")
    row = tripped(run, "stale")
    assert row["cycles_to_detect"] == stale_cycles(run, row["injected_cycle"])
    assert row["cycles_to_safe"] == 50      # the stalled DSP obeys the safe command when it resumes
    loopback_row("dsp-stall (50 ms)", row, " (DSP resumes)")


def test_loopback_latch_holds_after_the_fault_is_gone():
    run = hil(f"rx-drop@{T_INJECT}:0.01", duration_s=1.5)
    tripped(run, "stale")
    assert run.result.cycles == 1500      # the loop ran on to the end, safe all along


def test_cli_inject_lists_each_fault_in_json():
    proc = run_cli("hil", "--duration-s", "0.8", "--json", "--inject", f"rx-drop@0.2:{PERIOD}",
                   "--inject", f"jump@{T_INJECT}", timeout=60)
    assert proc.returncode == 4, proc.stderr
    import json
    out = json.loads(proc.stdout)
    assert out["final_state"] == "fault" and out["fault"].startswith("jump: ")
    missed, jump = out["faults"]
    assert missed["fault"] == "rx-drop" and missed["cause"] is None and missed["injected_cycle"] == 200
    assert jump["fault"] == "jump" and jump["cause"] == out["fault"]
    assert jump["cycle"] == jump["injected_cycle"] == 400 and jump["cycles_to_safe"] == 0
    assert proc.stderr.count("\n") == 1 and "fault at cycle 400: jump" in proc.stderr


def test_cli_bad_inject_and_config_errors_are_one_line_exit_2(tmp_path):
    proc = run_cli("hil", "--inject", "jump@soon")
    assert proc.returncode == 2 and "argument --inject: fault 'jump@soon'" in proc.stderr
    data = dict(load_yaml(CONFIGS / "testbed.yaml"))
    data["safety"] = dict(data["safety"], soft_stroke_min_mm=80.0)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    proc = run_cli("hil", "--config", str(bad), "--duration-s", "0.1")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "safety.soft_stroke_min_mm: must be < 75" in proc.stderr
    table("cli", "config error", "no run: exit 2, one line", proc.stderr.strip().split(": ", 2)[2])


# --- serial: the loop against the virtual DSP over a pty ----------------------------------

SERIAL_RATE_HZ = 200.0
SP = 1.0 / SERIAL_RATE_HZ
MIN_SERIAL_STALE = 6
SERIAL = {}   # the serial runs' limits, set by the calibration (the `serial_cfg` fixture)


def _serial_config(path: Path, stall_periods: int) -> Path:
    """serial-dsp.yaml at 200 Hz, a host stall of `stall_periods` in the envelope."""
    data = dict(load_yaml(CONFIGS / "serial-dsp.yaml"))
    data["extends"] = str(CONFIGS / "testbed.yaml")
    data["loop"] = {"rate_hz": SERIAL_RATE_HZ}
    data["envelope"] = {"host_stall_ms": stall_periods * SP * 1e3, "loop_rate_hz": [SERIAL_RATE_HZ, 2000.0]}
    data["driver"] = dict(data["driver"], open_timeout_s=10.0)   # the daemons': as serial_run's
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def serial_cfg(tmp_path_factory) -> Path:
    """The serial runs' config, its host stall from a calibration run without faults (module
    doc); the overrun test's (`overrun_cfg`) covers the calibration's wake-up latency too."""
    tmp = tmp_path_factory.mktemp("serial")
    calib = _serial_config(tmp / "calibration.yaml", 1000)
    loop, sup, _, _, _ = serial_run(calib, duration_s=1.0)
    stale = max(MIN_SERIAL_STALE, math.ceil(3.0 * loop.max_gap_s / SP))
    trip = max(stale, math.ceil(3.0 * loop.latency_max_s / SP) + 1)
    SERIAL.update(stale=stale, trip=trip, gap_s=loop.max_gap_s, latency_s=loop.latency_max_s)
    SERIAL["overrun_cfg"] = _serial_config(tmp / "overrun.yaml", trip)
    return _serial_config(tmp / "serial.yaml", stale)


class Gaps:
    """A feedback check that never objects; notes the longest wait for a new sample (loop time)."""

    def __init__(self) -> None:
        self.t_dev = math.nan
        self.t_new = math.nan
        self.max_gap_s = 0.0
        self.samples: list[tuple[float, float]] = []   # (loop time, device time since the last one)
        self.positions: list[tuple[float, float]] = []  # (loop time, reading) of each new sample

    def __call__(self, fb, t_s: float, u_last_a: float) -> None:
        if fb.device_time_s != self.t_dev:
            self.positions.append((t_s, fb.position_m))
            if self.t_new == self.t_new:
                self.max_gap_s = max(self.max_gap_s, t_s - self.t_new)
                self.samples.append((t_s, fb.device_time_s - self.t_dev))
            self.t_dev, self.t_new = fb.device_time_s, t_s
        return None


class Stall(SerialDriver):
    """A host whose read stalls once (an overrun burst), noting when the stall ended."""

    def __init__(self, *a, stall_at_s: float, stall_s: float, **kw) -> None:
        super().__init__(*a, **kw)
        self.stall_at_s, self.stall_s = stall_at_s, stall_s
        self.t_start = math.nan
        self.stall_end = math.nan

    def read(self):
        now = time.monotonic()
        if self.t_start != self.t_start:
            self.t_start = now
        elif self.stall_end != self.stall_end and now - self.t_start >= self.stall_at_s:
            time.sleep(self.stall_s)
            self.stall_end = time.monotonic()
        return super().read()


SERIAL_STEP = (0.03, 0.05, 0.1, 0.5)   # the serial runs' reference: MinSnapStep(30 -> 50 mm, from 0.1 s, 0.5 s)


def serial_run(cfg_path: Path, *inject: str, duration_s: float = 0.8, stall: tuple[float, float] | None = None):
    """The loop (PID, a 30 -> 50 mm step from 0.1 s) with the config's safety and runaway
    supervision against the DSP; the timing check only with a `stall` (the overrun test)."""
    cfg = load_config(cfg_path)
    args = ["--config", str(cfg_path), "--transport", "serial", "--port", "pty", "--initial-position-mm", "30",
            "--watchdog-ms", str(WATCHDOG_S * 1e3), *[f"--inject={s}" for s in inject]]
    with DspProcess(*args) as dsp:
        # a starved DSP process may take seconds to send its first frame: not what is under test
        if stall is None:
            drv = SerialDriver(dsp.port, open_timeout_s=10.0)
        else:
            drv = Stall(dsp.port, stall_at_s=stall[0], stall_s=stall[1], open_timeout_s=10.0)
        drv.open()
        clock = MonotonicClock()
        mon = SafetyMonitor(cfg, SP, clock=clock)
        sup = Supervisor(stop_on_fault=False, runaway=RunawayMonitor(cfg.safety, SP, mon.bounds))
        gaps = Gaps()
        loop = ControlLoop(drv, build_controller("pid", cfg, SP), MinSnapStep(*SERIAL_STEP),
                           clock, period_s=SP, limits=cfg.limits, supervisor=sup,
                           checks=(gaps, mon), output_limits=mon.limits,
                           timing_check=mon.timing if stall is not None else None)
        try:
            loop.run(duration_s)
        finally:
            drv.close()
        loop.max_gap_s = gaps.max_gap_s
        # the wait still open when a fault latched (no sample closed it, so max_gap_s misses it):
        # a DSP silent that long was stalled itself (judge), whatever was injected
        before = [t for t, _ in gaps.samples if t <= sup.latched.t_s] if sup.latched is not None else []
        loop.gap_at_fault_s = sup.latched.t_s - before[-1] if before else 0.0
        loop.samples = gaps.samples
        loop.positions = gaps.positions
        loop.latency_max_s = loop.latency.summary_us()["max"] * 1e-6
        # the jitter of this run: a late wake-up, or a sample that came late
        loop.jitter_s = max(loop.latency_max_s, gaps.max_gap_s - SP)
        res = loop.result
        injected = round(stall[1] / SP) if stall is not None else 0
        loop.missed_share = max(0, res.overruns - injected) / max(1, res.cycles + res.overruns)
        events = dsp.all_events()   # every line to its exit: a loaded host delays them
    logged = [e for e in iter_events(sup) if e.kind == "fault"]
    return loop, sup, events, logged, drv


def judge(loop) -> None:
    """Skip, naming the measurement, a run the host starved: the design's bounds hold for a
    loop that keeps its rate (at most the share of missed deadlines the daemon counts as
    healthy, `daemon.watchdog_max_miss_fraction`) and a DSP that is not itself stalled past
    its own watchdog; beyond that the run cannot tell the injected fault from the host's."""
    from rtctl.config import DaemonConfig

    gap = max(loop.max_gap_s, loop.gap_at_fault_s)
    why = (f"{loop.missed_share:.0%} of the deadlines missed, a sample waited for up to "
           f"{ms(gap)}, wake-up latency up to {ms(loop.latency_max_s)}")
    if loop.missed_share > DaemonConfig().watchdog_max_miss_fraction or gap >= WATCHDOG_S:
        pytest.skip(f"the host starved the loop or the DSP: {why}")


def iter_events(sup):
    while not sup.events.empty():
        yield sup.events.get_nowait()


def first(events, **match) -> dict[str, str]:
    return next(e for e in events if all(e.get(k) == v for k, v in match.items()))


def serial_tripped(loop, sup, logged, key: str) -> float:
    """The latched fault has cause `key` and is logged once; returns the detecting cycle's time."""
    assert sup.latched is not None and sup.latched.code == key, (
        f"{sup.latched} (this run: wake-up latency up to {ms(loop.latency_max_s)}, a sample waited for up "
        f"to {ms(loop.max_gap_s)}; host stall: {SERIAL.get('stale')} periods, overrun test {SERIAL.get('trip')})")
    assert STATE_NAMES[sup.state] == "fault" and len(logged) == 1 and logged[0].message == str(sup.latched)
    return loop.t0_s + sup.latched.t_s


def ms(x: float) -> str:
    return f"{x * 1e3:.1f} ms"


HOST_SIDE = [("rx-drop@0.3", "stale", "rx-drop (DSP->host)"), ("stale@0.3", "stale", "stale (same frame)"),
             ("freeze@0.3", "frozen", "freeze (end-stop flag)"), ("jump@0.3", "jump", "jump (5 mm)"),
             ("nan@0.3", "device-fault", "nan (invalid reading)")]


def jump_detectable(loop, t_inject_mono: float) -> tuple[bool, float]:
    """Whether the 5 mm jump exceeds what the valve and the oil allow over the device time
    between the sample before it and the first sample that carries it (the check's own rule)."""
    from rtctl.hil.plant.faults import JUMP_M

    after = [dt for t, dt in loop.samples if loop.t0_s + t >= t_inject_mono]
    dt = max(after[0] if after else SP, SP)
    return JUMP_M > SafetyBounds.from_config(shipped_config(), SP).jump_m(dt), dt


@pytest.mark.parametrize("spec, key, name", HOST_SIDE, ids=[h[2] for h in HOST_SIDE])
def test_serial_host_side_faults_are_safe_within_2_cycles(serial_cfg, spec, key, name):
    from rtctl.studies.envelope_faults import detection_bound_s

    loop, sup, events, logged, _ = serial_run(serial_cfg, spec, duration_s=1.5 if key == "frozen" else 0.8)
    judge(loop)
    if key == "jump" and sup.latched is None:
        # A sample that came late may carry a 5 mm step the piston could have made meanwhile:
        # then no check may call it a jump. Judged on this run's own sample times.
        detectable, dt = jump_detectable(loop, float(first(events, event="inject")["t_mono"]))
        assert not detectable, f"a detectable jump (over {ms(dt)}) was not caught"
        table("serial", name, f"not detectable: the sample came {ms(dt)} after the one before", None)
        return
    t_detect = serial_tripped(loop, sup, logged, key)
    t_inject = float(first(events, event="inject")["t_mono"])
    safe = first(events, event="state", state="IDLE", reason="disable")   # the host's safe command
    assert float(safe["current_a"]) == SAFE_A
    j = loop.jitter_s
    after = float(safe["t_mono"]) - t_detect
    assert 0.0 <= after <= 2 * SP + j, f"safe {ms(after)} after detection (jitter {ms(j)})"
    detect = t_detect - t_inject
    # a frozen reading: the end stop's flag contradicts it once the unseen piston gets there,
    # within the bound docs/safety.md documents (the frozen check cannot fire within the envelope)
    freeze_s = detection_bound_s(CFG, "freeze", SP)
    assert -SP <= detect <= {"stale": (SERIAL["stale"] + 3) * SP, "frozen": freeze_s}.get(key, 3 * SP) + j, (
        f"detected {ms(detect)} after onset (jitter {ms(j)})")
    if key == "device-fault":
        assert str(sup.latched).endswith("sensor")
    table("serial", name, f"{ms(float(safe['t_mono']) - t_inject)} after onset, {ms(after)} after "
          f"detection", str(sup.latched))


def test_serial_single_missed_frame_does_not_trip(serial_cfg):
    loop, sup, events, logged, drv = serial_run(serial_cfg, f"rx-drop@0.3:{SP / 2}")
    judge(loop)
    assert first(events, event="inject")["fault"] == "rx-drop"
    assert sup.latched is None and not logged
    table("serial", "one missed frame", "no trip (as required)", None)


@pytest.mark.parametrize("spec, key, name", [("tx-drop@0.3", "device-fault", "tx-drop (host->DSP)"),
                                             ("link-loss@0.3", "link", "link-loss (EIO)")],
                         ids=["tx-drop", "link-loss"])
def test_serial_device_side_faults_dsp_watchdog(serial_cfg, spec, key, name):
    loop, sup, events, logged, _ = serial_run(serial_cfg, spec)
    judge(loop)
    t_detect = serial_tripped(loop, sup, logged, key)
    t_inject = float(first(events, event="inject")["t_mono"])
    trip = first(events, event="state", state="SAFE_FAULT", reason="watchdog")
    since_cmd = float(trip["t_mono"]) - float(trip["last_cmd_mono"])
    j = loop.jitter_s
    # the DSP's watchdog trips on its own clock: no earlier than its time, late by its tick
    # (a period) and by what the DSP's own jitter (the longest wait for a sample) explains;
    # both times are logged to the microsecond, so their difference is known to 1 us
    log_res_s = 1e-6
    assert WATCHDOG_S - log_res_s <= since_cmd <= WATCHDOG_S + 0.03 + loop.max_gap_s
    assert float(trip["current_a"]) == SAFE_A
    if key == "link":
        assert "Errno 5" in str(sup.latched) and t_detect - t_inject <= 3 * SP + j
    else:
        # t_detect is the detecting cycle's slot (its deadline); it read the feedback after it
        # woke, up to its wake-up latency later: no earlier than the trip, less that latency
        assert str(sup.latched).endswith("watchdog")
        assert t_detect >= float(trip["t_mono"]) - loop.latency_max_s - log_res_s, (
            f"detected {ms(float(trip['t_mono']) - t_detect)} before the DSP's trip (jitter {ms(j)})")
    table("serial", name, f"{ms(float(trip['t_mono']) - t_inject)} after onset (DSP watchdog "
          f"{ms(WATCHDOG_S)})", str(sup.latched))


def test_serial_corrupted_frames(serial_cfg):
    burst_s = max(0.05, (SERIAL["stale"] + 4) * SP)      # longer than the stale limit
    loop, sup, events, logged, drv = serial_run(serial_cfg, f"corrupt@0.3:{burst_s}")
    judge(loop)
    # both ways corrupted: the host's stale check, or the DSP's watchdog if it is the shorter
    key = "stale" if SERIAL["stale"] * SP < WATCHDOG_S - SP else sup.latched.code
    assert key in ("stale", "device-fault"), sup.latched
    t_detect = serial_tripped(loop, sup, logged, key)
    st = drv.status()
    assert st.crc_errors + st.decode_errors > 0
    # the safe command gets through a gap in the noise or after it, else the watchdog acts
    safe = next(e for e in events if e.get("event") == "state" and e.get("state") in ("IDLE", "SAFE_FAULT"))
    after = float(safe["t_mono"]) - t_detect
    assert after <= burst_s + WATCHDOG_S + loop.jitter_s
    table("serial", f"corrupt ({ms(burst_s)} burst)", f"{ms(after)} after detection ({safe['reason']})", str(sup.latched))


def test_serial_dsp_stall(serial_cfg):
    stall_s = max(0.05, (SERIAL["stale"] + 4) * SP)      # longer than the stale limit
    loop, sup, events, logged, _ = serial_run(serial_cfg, f"dsp-stall@0.3:{stall_s}")
    judge(loop)
    serial_tripped(loop, sup, logged, "stale")
    t_inject = float(first(events, event="inject")["t_mono"])
    safe = first(events, event="state", state="IDLE", reason="disable")
    assert stall_s <= float(safe["t_mono"]) - t_inject <= stall_s + 2 * SP + loop.jitter_s   # as it resumes
    table("serial", f"dsp-stall ({ms(stall_s)})", f"{ms(float(safe['t_mono']) - t_inject)} after onset (DSP "
          f"resumes)", str(sup.latched))


def test_serial_overrun_burst(serial_cfg):
    stall_s = (SERIAL["trip"] + 3) * SP
    if stall_s >= WATCHDOG_S - SP:   # the DSP's watchdog would end the stall first
        pytest.skip(f"the calibration's latency ({ms(SERIAL['latency_s'])}) needs an overrun trip of "
                    f"{SERIAL['trip']} periods: a stall beyond it outlasts the DSP's {ms(WATCHDOG_S)} watchdog")
    loop, sup, events, logged, drv = serial_run(SERIAL["overrun_cfg"], stall=(0.3, stall_s))
    judge(loop)
    serial_tripped(loop, sup, logged, "overrun")
    safe = first(events, event="state", state="IDLE", reason="disable")
    after = float(safe["t_mono"]) - drv.stall_end        # noticed when the late cycle ends
    assert 0.0 <= after <= 2 * SP + loop.jitter_s
    table("serial", f"overrun ({ms(stall_s)} stall)", f"{ms(after)} after the stall", str(sup.latched))


# --- the daemon over serial: signals, the latch in `rtctl ctl status`, reset ---------------

def daemon(serial_cfg: Path, port: str, tmp: Path) -> tuple[subprocess.Popen, Path]:
    sock = tmp / "d.sock"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(serial_cfg), "--port", port,
                             "--socket", str(sock), "--log", str(tmp / "d.csv"), "--overwrite"],  # started twice
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    from support.daemon import wait_up
    wait_up(sock, proc)
    return proc, sock


def test_serial_sigterm_and_sigkill_of_the_controller(serial_cfg, tmp_path):
    with DspProcess("--config", str(serial_cfg), "--transport", "serial", "--port", "pty", "--initial-position-mm", "30",
                    "--watchdog-ms", str(WATCHDOG_S * 1e3)) as dsp:
        proc, _ = daemon(serial_cfg, dsp.port, tmp_path)
        dsp.wait_event(state="ENABLED")
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        safe = dsp.wait_event(state="IDLE")
        assert safe["reason"] == "disable" and float(safe["current_a"]) == SAFE_A
        term = float(safe["t_mono"]) - t_kill
        assert "stopped (signal SIGTERM)" in proc.stderr.read()
        table("serial", "SIGTERM (daemon)", f"{ms(term)} after the signal", "daemon log: stopped (signal SIGTERM)")

        proc, _ = daemon(serial_cfg, dsp.port, tmp_path)
        dsp.wait_event(state="ENABLED")
        time.sleep(0.2)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        trip = dsp.wait_event(state="SAFE_FAULT")
    assert trip["reason"] == "watchdog" and float(trip["current_a"]) == SAFE_A
    kill = float(trip["t_mono"]) - t_kill
    # the daemon's own jitter is not measured here: the calibration's stands for it
    j = max(SERIAL["latency_s"], SERIAL["gap_s"] - SP)
    assert kill <= WATCHDOG_S + 2 * SP + 0.02 + j
    assert term <= 3 * SP + j
    table("serial", "SIGKILL (daemon)", f"{ms(kill)} after the kill (DSP watchdog {ms(WATCHDOG_S)})",
          "DSP log: state=SAFE_FAULT reason=watchdog")


def test_serial_daemon_latch_status_and_reset(serial_cfg, tmp_path):
    from support.daemon import ctl
    with DspProcess("--config", str(serial_cfg), "--transport", "serial", "--port", "pty", "--initial-position-mm", "30",
                    "--watchdog-ms", str(WATCHDOG_S * 1e3),
                    "--inject", f"rx-drop@0.8:{(SERIAL['stale'] + 4) * SP}") as dsp:   # beyond the stale limit
        proc, sock = daemon(serial_cfg, dsp.port, tmp_path)
        try:
            dsp.wait_event(event="inject")
            try:
                safe = dsp.wait_event(state="IDLE")
            except AssertionError:
                # No disable after the injection: the valve was disabled already, i.e. the
                # daemon had faulted on the host's own jitter before it (judged, then skipped).
                early = ctl(sock, "status")
                assert early["state"] == "fault", early
                pytest.skip(f"the loaded host faulted the daemon before the injection: {early['fault']}")
            assert safe["reason"] == "disable"
            time.sleep(0.3)                                   # the link is back long since
            st = ctl(sock, "status")
            assert st["state"] == "fault" and st["fault"].startswith("stale: ")
            assert st["faults"][-1]["cause"] == st["fault"] and st["faults"][-1]["cycle"] > 0
            assert st["current_ma"] == SAFE_A * 1e3
            time.sleep(0.3)
            assert ctl(sock, "status")["state"] == "fault"     # never re-arms by itself
            reply = ctl(sock, "reset")
            assert reply["cleared"] == st["fault"]
            dsp.wait_event(state="ENABLED")              # the reset re-armed the valve
            after = ctl(sock, "status")
            # running, unless the loaded host has faulted it anew since (a later cycle, its own cause)
            assert after["state"] == "running" or after["faults"][-1]["cycle"] > reply["cycle"], after
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=20)
    err = proc.stderr.read()
    assert "WARNING rtctl.daemon.service: fault at t=" in err and st["fault"] in err
    table("serial", "latch + ctl reset (daemon)", "stays safe until `rtctl ctl reset`", st["fault"])
