"""Fault specs and schedules (rtctl.hil.plant.faults), and each fault as the loopback driver injects it."""

from __future__ import annotations

import math

import pytest

from conftest import shipped_config
from rtctl.hil.plant import faults as F
from rtctl.drivers.base import DriverIOError
from rtctl.drivers.wire.protocol import FAULT_WATCHDOG
from rtctl.drivers.backends.loopback import ENABLED, IDLE, SAFE_FAULT, LoopbackDriver

DT = 1e-3
U = 0.004      # 4 mA: the piston moves ~32 mm/s


# --- specs --------------------------------------------------------------------------------

def test_parse_with_and_without_duration():
    assert F.parse_fault("rx-drop@1.0:0.001") == F.FaultSpec("rx-drop", 1.0, 0.001)
    assert F.parse_fault(" JUMP@2 ") == F.FaultSpec("jump", 2.0, math.inf)
    assert F.parse_fault("overrun@0.5") == F.FaultSpec("overrun", 0.5, F.DEFAULT_DURATION_S["overrun"])
    assert str(F.parse_fault("rx-drop@1.0:0.001")) == "rx-drop@1:0.001"
    assert str(F.parse_fault("nan@1.5")) == "nan@1.5"
    assert set(F.FAULT_NAMES) == {"link-loss", "rx-drop", "tx-drop", "corrupt", "stale", "freeze",
                                  "jump", "nan", "overrun", "dsp-stall", "clock-freeze", "clock-rewind",
                                  "valve-stuck", "sign-error", "observer-divergence"}


@pytest.mark.parametrize("spec, words", [
    ("jump", "expected FAULT@SECONDS[:DURATION]"),
    ("smoke@1", "unknown fault 'smoke'; choose one of link-loss, rx-drop"),
    ("jump@soon", "start 'soon' is not a number of seconds"),
    ("jump@-1", "start must be a finite number of seconds >= 0"),
    ("jump@inf", "start must be a finite number of seconds >= 0"),
    ("jump@1:0", "duration must be > 0 seconds"),
    ("jump@1:x", "duration 'x' is not a number of seconds"),
    ("jump@1:nan", "duration must be a number of seconds"),
    ("overrun@1:inf", "an overrun needs a finite duration"),
])
def test_bad_specs_are_one_line(spec, words):
    with pytest.raises(F.FaultSpecError) as err:
        F.parse_fault(spec)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"fault {spec!r}: ") and words in msg


def test_schedule_cycles_edges_and_onset():
    sched = F.FaultSchedule(F.parse_faults(["rx-drop@1.0:0.001", "freeze@1.002:0.0025"]), DT)
    assert [(e.start_cycle, e.n_cycles) for e in sched.events] == [(1000, 1), (1002, 3)]
    masks = [sched.step(c) for c in range(998, 1007)]
    assert masks == [0, 0, F.RX_DROP, 0, F.FREEZE, F.FREEZE, F.FREEZE, 0, 0]
    sched.reset()
    sched.step(1001)
    assert sched.onset == -1
    sched.step(1002)
    assert sched.rising == F.FREEZE and sched.onset == 1002 and sched.events[1].applied_cycle == 1002
    sched.step(1003)
    assert sched.rising == 0 and sched.mask == F.FREEZE


def test_short_fault_still_lasts_one_cycle():
    e = F.FaultEvent(F.FaultSpec("nan", 0.0105, 1e-6), DT)
    assert (e.start_cycle, e.n_cycles) == (11, 1)


# --- loopback injection -------------------------------------------------------------------

def driver(*specs: str, x0_m: float = 0.03) -> LoopbackDriver:
    cfg = shipped_config()
    d = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, x0_m, faults=F.parse_faults(specs),
                       safe_current_a=cfg.limits.safe_current_a)
    d.open()
    return d


def run(d: LoopbackDriver, n: int, u: float = U, enable: bool = True) -> list[tuple]:
    """n host cycles (read, write); per cycle (cycle, seq, position, fresh, age, faults, x_true)."""
    out = []
    for _ in range(n):
        fb = d.read()
        out.append((d.cycle, fb.seq, fb.position_m, fb.fresh, fb.age_s, fb.device_faults, d.plant.x_m))
        d.write(u, enable)
    return out


def test_without_faults_the_sequence_is_the_cycle_and_nothing_is_spoilt():
    d = driver()
    rows = run(d, 50)
    assert all(r[0] == r[1] and r[3] and r[4] == 0.0 and r[5] == 0 for r in rows)
    assert all(abs(r[2] - r[6]) <= 0.5 * shipped_config().encoder.resolution_m + 1e-12 for r in rows)
    assert d.safe_cycle == -1 and d.device_state == ENABLED


def test_rx_drop_loses_feedback_but_the_plant_moves_on():
    d = driver("rx-drop@0.010:0.003")
    rows = run(d, 20)
    lost = [r for r in rows if not r[3]]
    assert [r[0] for r in lost] == [10, 11, 12]
    assert [r[4] for r in lost] == pytest.approx([DT, 2 * DT, 3 * DT])
    assert all(r[1] == 9 for r in lost) and lost[-1][6] > lost[0][6]   # stale seq, piston moving
    assert rows[13][3] and rows[13][1] == 10                           # next frame: seq + 1


def test_tx_drop_trips_the_device_watchdog_and_latches():
    d = driver("tx-drop@0.010")
    rows = run(d, 150, u=0.002)
    wd = round(d.watchdog_s / DT)
    assert d.safe_cycle == 10 + wd and d.watchdog_trips == 1 and d.device_state == SAFE_FAULT
    assert d.applied_a == 0.0
    first = next(r for r in rows if r[5] & FAULT_WATCHDOG)
    assert first[0] == d.safe_cycle + 1                # the next sample reports it
    # the plant held the last current until the trip, then stopped
    x_trip = d.plant.x_m
    run(d, 20, u=0.002)
    assert d.plant.x_m == pytest.approx(x_trip, abs=2e-5)


def test_watchdog_latch_needs_enable_zero():
    d = driver("tx-drop@0.010:0.2")
    run(d, 250, u=0.002)                               # link back after 200 ms
    assert d.device_state == SAFE_FAULT and d.read().device_faults & FAULT_WATCHDOG
    run(d, 1, u=0.0, enable=False)
    assert d.device_state == IDLE and not d.read().device_faults & FAULT_WATCHDOG
    run(d, 1, u=0.002)
    assert d.device_state == ENABLED and d.applied_a == 0.002


def test_link_loss_is_eio_both_ways_and_the_device_goes_safe():
    d = driver("link-loss@0.010")
    run(d, 10)
    with pytest.raises(DriverIOError, match=r"Errno 5"):
        d.read()
    for _ in range(round(d.watchdog_s / DT) + 2):      # the world goes on while the host tries
        with pytest.raises(DriverIOError, match=r"Errno 5"):
            d.write(U, True)
    assert d.device_state == SAFE_FAULT and d.applied_a == 0.0


def test_corrupt_frames_are_caught_by_the_crc_and_never_delivered():
    d = driver("corrupt@0.010:0.040")
    rows = run(d, 60)
    bad = rows[10:50]
    st = d.status()
    assert not any(r[3] for r in bad)                                 # every feedback frame lost
    assert st.crc_errors + st.decode_errors >= 40 and st.crc_errors > 0
    assert d.device_rx_errors == 40                                   # and every command
    assert all(r[3] for r in rows[50:]) and rows[50][1] == 10         # then frames again
    # the device kept the last good command (zero-order hold, within its watchdog time)
    assert rows[50][6] - rows[10][6] > 1e-3 and d.watchdog_trips == 0


def test_stale_repeats_the_frame_freeze_sticks_jump_offsets_nan():
    d = driver("stale@0.010:0.003", "freeze@0.020:0.005", "jump@0.030:0.002", "nan@0.040:0.001")
    rows = run(d, 45)
    res = shipped_config().encoder.resolution_m
    stale = rows[10:13]
    assert all(r[3] and r[1] == 9 and r[2] == rows[9][2] for r in stale)
    frozen = rows[20:25]
    assert all(r[3] and r[2] == rows[19][2] for r in frozen) and [r[1] for r in frozen] == [17, 18, 19, 20, 21]
    assert frozen[-1][6] - frozen[0][6] > 5 * res                     # the piston moved meanwhile
    jumped = rows[30:32]
    assert all(abs(r[2] - r[6] - F.JUMP_M) <= res for r in jumped)     # from 30 mm: up
    assert abs(rows[32][2] - rows[32][6]) <= res
    assert math.isnan(rows[40][2]) and math.isfinite(rows[41][2])


def test_jump_points_to_mid_stroke():
    d = driver("jump@0.005:0.001", x0_m=0.06)
    rows = run(d, 8)
    assert rows[5][2] - rows[5][6] == pytest.approx(-F.JUMP_M, abs=1e-5)


def test_overrun_stalls_the_host_once_and_the_world_goes_on():
    stalls = []
    cfg = shipped_config()
    d = LoopbackDriver(cfg.plant, cfg.encoder, DT, None, 0.03, faults=F.parse_faults(["overrun@0.010"]),
                       stall=stalls.append)
    d.open()
    run(d, 11)
    assert stalls == [0.01] and d.cycle == 11 + 10
    run(d, 30)
    assert stalls == [0.01]


def test_dsp_stall_holds_the_valve_and_then_obeys():
    d = driver("dsp-stall@0.010:0.020")
    rows = run(d, 10, u=0.002)
    rows += run(d, 20, u=0.0, enable=False)            # the host goes safe; the stalled DSP holds
    assert not any(r[3] for r in rows[10:30]) and d.device_state == ENABLED and d.safe_cycle == -1
    assert rows[29][6] > rows[10][6] + 1e-4            # still driven by the held 2 mA
    rows += run(d, 2, u=0.0, enable=False)
    assert d.safe_cycle == 30 and d.device_state == IDLE and d.watchdog_trips == 0
    assert rows[30][3]


# --- the virtual DSP's command line -------------------------------------------------------

@pytest.mark.parametrize("spec, words", [
    ("smoke@1", "argument --inject: fault 'smoke@1': unknown fault 'smoke'"),
    ("overrun@1", "rtctl: fault overrun@1: an overrun is a host-side fault"),
    ("sign-error@1", "rtctl: fault sign-error@1: sign-error is a host-side fault"),
])
def test_dsp_refuses_bad_faults_with_exit_2(spec, words):
    import subprocess
    import sys

    from conftest import ROOT
    proc = subprocess.run([sys.executable, "-m", "rtctl.hil.dsp", "--transport", "serial", "--port", "pty",
                           "--inject", spec], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr
