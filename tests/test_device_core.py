"""The one device core (rtctl.hil.plant.device): its rules on a fake clock, and the same fault
script through the loopback driver (lockstep) and the virtual DSP process (a pty, wall clock)."""

from __future__ import annotations

import math
import os
import queue
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from conftest import ROOT, shipped_config
from rtctl.hil.plant import faults as F
from rtctl.hil.plant.faults import parse_faults
from rtctl.drivers.wire import protocol, serial_codec
from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.drivers.wire.protocol import (FAULT_END_STOP, FAULT_OVERCURRENT, FAULT_SENSOR, FAULT_WATCHDOG,
                                    STATE_ENABLED, STATE_IDLE, STATE_NAMES, STATE_SAFE_FAULT)
from rtctl.core.params import DisturbanceParams
from rtctl.hil.dsp.runner import DspCore, DspSettings
from rtctl.hil.plant.device import INVALID_COUNTS, NEW_FRAME, NO_FRAME, REPEATED_FRAME, DeviceCore
from support.dsp import DspProcess, parse

CFG = shipped_config()
RATED_A = CFG.plant.rated_current_a
RES_M = CFG.encoder.resolution_m
T = 1e-3


def core(watchdog_s: float = 0.1) -> tuple[DeviceCore, list[tuple[str, str]]]:
    seen: list[tuple[str, str]] = []
    c = DeviceCore(CFG.plant, CFG.encoder, safe_current_a=0.0, watchdog_s=watchdog_s,
                   on_state=lambda state, reason, t: seen.append((STATE_NAMES[state], reason)))
    return c, seen


# --- the core on a fake clock ----------------------------------------------------------------

def test_state_machine_and_the_latch():
    c, seen = core()
    c.command(1, True, 0.004, 0.0)
    assert c.state == STATE_ENABLED and c.current_a == 0.004
    c.command(2, False, 0.004, T)
    assert c.state == STATE_IDLE and c.current_a == 0.0
    c.command(3, True, 0.004, 2 * T)
    assert not c.check_watchdog(2 * T + 0.1)                     # exactly the watchdog time: not yet
    assert c.check_watchdog(2 * T + 0.1 + T) and c.state == STATE_SAFE_FAULT
    assert c.faults == FAULT_WATCHDOG and c.current_a == 0.0 and c.watchdog_trips == 1
    c.command(4, True, 0.004, 0.2)                               # enable = 1 does not leave it
    assert c.state == STATE_SAFE_FAULT and c.current_a == 0.0
    c.command(5, False, 0.0, 0.2)
    assert c.state == STATE_IDLE and c.faults == 0
    assert seen == [("ENABLED", "enable"), ("IDLE", "disable"), ("ENABLED", "enable"),
                    ("SAFE_FAULT", "watchdog"), ("IDLE", "fault_cleared_by_enable=0")]


def test_the_watchdog_on_a_counted_clock_is_free_of_binary_noise():
    # n T - m T is not (n - m) T in binary: 0.5 - 0.4 = 0.09999999999999998
    c, _ = core()
    for m in range(0, 3000, 7):
        c.reset()
        c.command(1, True, 0.001, m * T)
        assert not c.check_watchdog((m + 100) * T) and c.check_watchdog((m + 101) * T), m


def test_a_repeated_sequence_number_does_not_feed_the_watchdog():
    c, _ = core()
    c.command(7, True, 0.001, 0.0)
    for k in range(1, 150):
        c.command(7, True, 0.001, k * T)
        if c.check_watchdog(k * T):
            break
    assert k == 101 and c.repeats == 101 and c.state == STATE_SAFE_FAULT


def test_over_range_current_is_clamped_and_flagged_until_an_in_range_one():
    c, _ = core()
    c.command(1, True, -3 * RATED_A, 0.0)
    assert c.current_a == -RATED_A and c.faults == FAULT_OVERCURRENT
    c.command(2, True, RATED_A, T)                                # the rating itself is in range
    assert c.current_a == RATED_A and c.faults == 0
    c.command(3, False, 5 * RATED_A, 2 * T)                       # not enabled: safe, no fault
    assert c.current_a == 0.0 and c.faults == 0


def test_stale_freeze_jump_and_nan_frames():
    c, _ = core()
    c.set_end_stop(False)
    assert c.feedback(3000, 0.0) == NEW_FRAME and (c.frame_counts, c.frame_seq) == (3000, 0)
    c.inject(F.STALE)
    assert c.feedback(3010, T) == REPEATED_FRAME and (c.frame_counts, c.frame_seq) == (3000, 0)
    c.inject(F.FREEZE)
    assert c.feedback(3020, 2 * T) == NEW_FRAME and (c.frame_counts, c.frame_seq) == (3000, 1)
    assert c.feedback(3030, 3 * T) == NEW_FRAME and c.frame_counts == 3000       # the last reading sent
    c.inject(F.JUMP)
    jump = round(F.JUMP_M / RES_M)
    assert c.feedback(3040, 4 * T) == NEW_FRAME and c.frame_counts == 3040 + jump   # below mid-stroke: up
    c.inject(0)
    c.inject(F.JUMP)
    assert c.feedback(6000, 5 * T) == NEW_FRAME and c.frame_counts == 6000 - jump   # above: down
    c.inject(F.NAN)
    assert c.feedback(3050, 6 * T) == NEW_FRAME
    assert not c.frame_valid and c.frame_counts == INVALID_COUNTS and c.frame_faults & FAULT_SENSOR
    c.inject(F.FREEZE)                                            # after an invalid reading: this one
    assert c.feedback(3060, 7 * T) == NEW_FRAME and c.frame_counts == 3060 and c.frame_valid
    word = protocol.FEEDBACK.decode(c.feedback_word().to_bytes(8, "little"))
    assert (word["position"], word["seq"], word["time"]) == (3060, 6, pytest.approx(0.007))


def test_a_stalled_device_obeys_nothing_trips_nothing_and_sends_nothing():
    c, _ = core()
    c.command(1, True, 0.002, 0.0)
    c.stalled = True
    c.command(2, False, 0.0, T)
    assert c.state == STATE_ENABLED and c.current_a == 0.002
    assert not c.check_watchdog(1.0) and c.feedback(3000, 1.0) == NO_FRAME
    c.stalled = False
    c.command(3, False, 0.0, 1.0)
    assert c.state == STATE_IDLE and c.watchdog_trips == 0


def test_heartbeat_word():
    c, _ = core()
    c.command(1, True, 0.001, 0.0)
    c.check_watchdog(1.0)
    c.rx_ok, c.rx_errors = 5, 2
    c.set_end_stop(True)
    hb = protocol.HEARTBEAT.decode(c.heartbeat_word().to_bytes(8, "little"))
    assert hb == {"state": STATE_SAFE_FAULT, "lock": 1, "faults": FAULT_WATCHDOG | FAULT_END_STOP, "rx_ok": 5,
                  "rx_errors": 2, "watchdog_trips": 1}


def test_the_loopback_has_the_devices_rules():
    """The loopback's device end is the device core: the current clamp, and the watchdog when
    the commands stop arriving (lost on the link: tx-drop)."""
    d = LoopbackDriver(CFG.plant, CFG.encoder, T, None, 0.03, faults=parse_faults(["tx-drop@0.01:0.5"]))
    d.open()
    d.write(2 * RATED_A, True)
    assert d.applied_a == RATED_A and d.read().device_faults == FAULT_OVERCURRENT
    for _ in range(150):
        d.write(0.001, True)
    assert d.device_state == STATE_SAFE_FAULT and d.read().device_faults & FAULT_WATCHDOG


def test_both_device_ends_step_the_servo_alike():
    """The same commands, one per period, through the loopback (lockstep) and the DSP's core
    (a tick at each period boundary): the same readings at the same device times, bit for
    bit, under a turbulent force, however the DSP's feedback rate divides its loop rate."""
    force = DisturbanceParams(constant_n=150.0, sine_amplitude_n=60.0, sine_frequency_hz=3.0,
                              turbulence_rms_n=40.0, turbulence_bandwidth_hz=20.0, seed=3)
    currents = [0.004 * math.sin(0.013 * k) + 0.001 for k in range(600)]
    lb = LoopbackDriver(CFG.plant, CFG.encoder, T, force, 0.03, watchdog_s=0.05)
    lb.open()
    lockstep = []
    for current in currents:
        fb = lb.read()
        lockstep.append((round(fb.position_m / RES_M), fb.device_time_s))
        lb.write(current, True)
    for div in (1, 3):
        sent: list[bytes] = []
        dsp = DspCore(CFG.plant, CFG.encoder, DspSettings(feedback_rate_hz=1 / (div * T), x0_m=0.03,
                                                          watchdog_s=0.05),
                      lambda cid, p: sent.append(p) if cid == protocol.CMD_FEEDBACK else None,
                      disturbance=force)
        dsp.start(0.0)
        buf = bytearray(protocol.COMMAND.length)
        for seq, current in enumerate(currents, 1):
            protocol.pack_command(buf, 0, seq, True, current)
            dsp.receive(protocol.CMD_COMMAND, bytes(buf), seq * T - T)
            dsp.tick(seq * T - T)
        words = [protocol.FEEDBACK.decode(p) for p in sent]
        assert [(w["position"], w["time"]) for w in words] == [
            (c, pytest.approx(t, abs=1e-9)) for c, t in lockstep[::div]]
    assert lockstep[-1][0] != lockstep[0][0]          # it moved
    assert lb.device_state == dsp.device.state == STATE_ENABLED and dsp.overruns == 0


def test_a_serial_or_can_run_imports_nothing_of_the_simulator():
    code = ("import sys, rtctl.daemon.service, rtctl.drivers.registry as r; r.driver_class('serial'); "
            "r.driver_class('can'); print(sorted(m for m in sys.modules if m.startswith('rtctl.hil')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --- one fault script, two devices ------------------------------------------------------------

WATCHDOG_S = 0.2
SETTLE_S = 0.05        # a phase is judged after this much of it: frames in flight
# From the first enable (both devices time their faults from it): each well inside a phase.
INJECT = ("nan@0.1:0.08", "stale@0.48:0.02", "freeze@0.53:0.05")
STILL_S = 0.03         # a valid reading this long unchanged: the encoder stuck (or the piston at rest)


@dataclass(frozen=True)
class Phase:
    duration_s: float
    enable: bool | None        # None: the host is silent
    current_a: float = 0.0
    repeat: bool = False       # the same sequence number as the command before


SCRIPT = (
    Phase(0.30, True, 0.001),                    # enable; an invalid reading injected
    Phase(0.10, True, -2.5 * RATED_A),           # over the rating
    Phase(0.25, True, 0.002),                    # moving: stale frames, then a frozen reading
    Phase(0.50, True, 0.001, repeat=True),       # repeated commands: the watchdog trips
    Phase(0.15, True, 0.001),                    # enable = 1 does not leave SAFE_FAULT
    Phase(0.15, False),                          # enable = 0 does, and clears the latch
    Phase(0.15, True, 0.001),
    Phase(0.50, None),                           # silence past the watchdog
    Phase(0.15, False),
    Phase(0.15, True, 0.001),
    Phase(0.20, False),
)
EXPECTED_STATES = [("ENABLED", "enable"), ("SAFE_FAULT", "watchdog"), ("IDLE", "fault_cleared_by_enable=0"),
                   ("ENABLED", "enable"), ("SAFE_FAULT", "watchdog"), ("IDLE", "fault_cleared_by_enable=0"),
                   ("ENABLED", "enable"), ("IDLE", "disable")]
BITS = FAULT_WATCHDOG | FAULT_OVERCURRENT | FAULT_SENSOR
# Per phase: (fault bits seen, a frame repeated, a reading held for STILL_S); while moving the
# reading changes every millisecond or two, at rest (safe current) it stands still.
EXPECTED_FRAMES = [(FAULT_SENSOR, False, False), (FAULT_OVERCURRENT, False, False), (0, True, True),
                   (FAULT_WATCHDOG, False, True), (FAULT_WATCHDOG, False, True), (0, False, True),
                   (0, False, False), (FAULT_WATCHDOG, False, True), (0, False, True), (0, False, False),
                   (0, False, True)]

Frame = tuple[float, int, int, int]   # (time, seq, reading in counts, fault bits)


def judge(frames: list[Frame]) -> tuple[int, bool, bool]:
    """A phase's frames: the fault bits seen, whether a frame came twice, whether a valid
    reading stood still for STILL_S."""
    bits, repeated, longest = 0, False, 0.0
    last: Frame | None = None
    since = math.nan
    for frame in frames:
        t, seq, counts, faults = frame
        bits |= faults
        if last is not None and seq == last[1]:
            repeated = True
            continue
        if last is None or counts != last[2] or faults & FAULT_SENSOR:
            since = t
        longest = max(longest, t - since)
        last = frame
    return bits & BITS, repeated, longest >= STILL_S


def commands(phase: Phase, seq: int) -> int:
    return seq if phase.repeat else (seq + 1) & 0xFF


def run_loopback() -> tuple[list[tuple[str, str]], list[tuple[int, bool, bool]]]:
    """The script in lockstep: one command (or none) per period."""
    d = LoopbackDriver(CFG.plant, CFG.encoder, T, None, 0.0375, faults=F.parse_faults(INJECT),
                       safe_current_a=0.0, watchdog_s=WATCHDOG_S)
    seen: list[tuple[str, str]] = []
    d.device.on_state = lambda state, reason, t: seen.append((STATE_NAMES[state], reason))
    d.open()
    seq, judged = 0, []
    for phase in SCRIPT:
        frames = []
        for cycle in range(round(phase.duration_s / T)):
            if phase.enable is None:
                d.coast(T)
            else:
                seq = commands(phase, seq)
                d.send_command(seq, phase.enable, phase.current_a)
            if cycle * T >= SETTLE_S:
                dev = d.device
                frames.append((dev.frame_time_s, dev.frame_seq, dev.frame_counts, dev.frame_faults))
        judged.append(judge(frames))
    return seen, judged


class Pty:
    """The host's end of the virtual DSP's pty: raw frames out, FEEDBACK frames in."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.frames: list[Frame] = []               # at the time of arrival
        self.decoder = serial_codec.FrameDecoder(self._frame)
        self.buf = bytearray(protocol.COMMAND.length)
        os.write(self.fd, b"\x00")                 # a delimiter: the DSP's decoder syncs on it

    def _frame(self, cmd_id: int, payload: bytes) -> None:
        if cmd_id == protocol.CMD_FEEDBACK:
            w = int.from_bytes(payload, "little")
            seq, counts, faults = (protocol.FEEDBACK.field(name).raw(w) for name in ("seq", "position", "faults"))
            self.frames.append((time.monotonic(), seq, counts, faults))

    def send(self, seq: int, enable: bool, current_a: float) -> None:
        protocol.pack_command(self.buf, 0, seq, enable, current_a)
        os.write(self.fd, serial_codec.frame(protocol.CMD_COMMAND, self.buf))

    def drain(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return
            if not data:
                return
            self.decoder.feed(data)

    def close(self) -> None:
        os.close(self.fd)


def run_dsp(dsp: DspProcess) -> tuple[list[tuple[str, str]], list[tuple[int, bool, bool]], float]:
    """The script on the wall clock, a command about every millisecond; also the longest gap
    between two commands the host meant to send back to back (its own jitter)."""
    pty = Pty(dsp.port)
    seq, bounds, gap = 0, [], 0.0
    last = math.nan
    try:
        for phase in SCRIPT:
            start = time.monotonic()
            while (now := time.monotonic()) < start + phase.duration_s:
                if phase.enable is not None:
                    seq = commands(phase, seq)
                    pty.send(seq, phase.enable, phase.current_a)
                    gap = max(gap, now - last) if last == last else gap
                    last = now
                else:
                    last = math.nan
                pty.drain()
                time.sleep(T)
            bounds.append((start + SETTLE_S, start + phase.duration_s))
        time.sleep(0.05)
        pty.drain()
    finally:
        pty.close()
    judged = [judge([f for f in pty.frames if a <= f[0] < b]) for a, b in bounds]
    return _states(dsp), judged, gap


def _states(dsp: DspProcess) -> list[tuple[str, str]]:
    dsp.stop()
    seen = []
    while True:
        try:
            ev = parse(dsp.lines.get(timeout=1.0))
        except queue.Empty:
            return seen
        if ev.get("event") == "state":
            seen.append((ev["state"], ev["reason"]))


def test_one_fault_script_gives_the_same_device_states_on_both_devices():
    """Enable edges, an over-range current, repeated commands and silence past the watchdog,
    and injected invalid, stale and frozen readings: the same transitions, and per phase the
    same fault bits and frames. On the wall clock the phases' bounds are the design's (the
    watchdog time, frames in flight for SETTLE_S); a host whose commands came further apart
    than that margin short of a watchdog time cannot tell the device's behaviour from its
    own, and is skipped."""
    lockstep_states, lockstep_frames = run_loopback()
    assert lockstep_states == EXPECTED_STATES
    assert lockstep_frames == EXPECTED_FRAMES
    # the loopback above runs the device core's default action, zero-current
    with DspProcess("--transport", "serial", "--port", "pty", "--initial-position-mm", "37.5",
                    "--safe-action", "zero-current", "--watchdog-ms", str(WATCHDOG_S * 1e3), *[f"--inject={spec}" for spec in INJECT]) as dsp:
        wall_states, wall_frames, gap = run_dsp(dsp)
    if gap >= WATCHDOG_S - SETTLE_S:
        pytest.skip(f"the host sent no command for {gap * 1e3:.0f} ms (watchdog {WATCHDOG_S * 1e3:.0f} ms)")
    assert wall_states == lockstep_states
    assert wall_frames == lockstep_frames
