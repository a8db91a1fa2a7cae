"""Loopback driver: the simulated servo in the driver's slot, advanced in lockstep.

Each `write()` holds the current over one loop period and steps the simulated servo
(rtctl.hil.plant.servo: the device core, the plant, the encoder, the water-flow force) by
it; the next `read()` returns the encoder sample taken at the end of that period. A run
is therefore deterministic and as fast as the host computes it.

The device end is the virtual DSP's (rtctl.hil.plant.device: state machine, watchdog,
current clamp, feedback frame, device-side faults), run on the clock cycle x period.
Faults scheduled with `faults=` (rtctl.hil.plant.faults) are injected at whole device
cycles: cycle c is the period that starts with sample c, so a fault at cycle c spoils the
sample the host reads in its cycle c (or the command it writes then). The link faults are
this driver's own: a frame lost on the link (rx-drop, link-loss, corrupt) is not counted
by the host, so the feedback's sequence number counts the frames that arrived. A cycle
without an active fault allocates nothing; corrupted frames are really encoded, damaged
and decoded (serial codec).

The host's view of an invalid reading (nan) is a NaN position without FAULT_SENSOR: the
device core reports the bit, as the virtual DSP does on the wire, but here the host sees
the reading itself (its non-finite check, not the device-fault check, trips).

Registered as any backend (rtctl.drivers.registry): its world (plant, encoder, period,
disturbance, start, safe current, and for a study the faults) comes from the run
(RUN_OPTIONS), the device's watchdog time may come from the config's `driver:` section.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence

from rtctl.hil.plant import faults as F
from rtctl.drivers.wire import protocol, serial_codec
from rtctl.drivers.base import Driver, DriverIOError, DriverStatus, Feedback, ProtocolError
from rtctl.drivers.wire.protocol import FAULT_SENSOR
from rtctl.hil.plant.device import DEFAULT_WATCHDOG_S, NEW_FRAME, NO_FRAME
from rtctl.hil.plant.disturbance import DelayedDisturbance, Disturbance
from rtctl.hil.plant.servo import SimulatedServo
from rtctl.core.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.core.safe_action import SafeAction

IDLE, ENABLED, SAFE_FAULT = protocol.STATE_IDLE, protocol.STATE_ENABLED, protocol.STATE_SAFE_FAULT
_LINK_DROPS_FEEDBACK = F.LINK_LOSS | F.RX_DROP
_COMMAND = protocol.COMMAND
_CMD_SEQ, _CMD_EN, _CMD_CUR = (_COMMAND.field(n) for n in ("seq", "enable", "current"))
_FB_POS = protocol.FEEDBACK.field("position")
_SEQ_MASK = _CMD_SEQ.mask
EIO_MESSAGE = "loopback: [Errno 5] Input/output error (link lost)"


class LoopbackDriver(Driver):
    """The simulated water-jet servo, stepped by one `period_s` per command."""

    name = "loopback"
    OPTION_RANGES = {"watchdog_s": (1e-3, 10.0)}
    RUN_OPTIONS = frozenset({"plant", "encoder", "period_s", "disturbance", "x0_m", "safe_current_a",
                             "safe_action", "faults", "stall", "seed"})

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, period_s: float,
                 disturbance: DisturbanceParams | None = None, x0_m: float = 0.0, *,
                 faults: Sequence[F.FaultSpec] = (), safe_current_a: float = 0.0,
                 safe_action: SafeAction | None = None,
                 watchdog_s: float = DEFAULT_WATCHDOG_S,
                 stall: Callable[[float], None] = time.sleep, seed: int = 0) -> None:
        self.servo = SimulatedServo(plant, encoder, period_s, disturbance, x0_m,
                                    safe_current_a=safe_current_a, watchdog_s=watchdog_s,
                                    safe_action=safe_action)
        self.device = self.servo.device
        self.plant = self.servo.plant
        self.params = plant
        self.period_s = period_s
        self.x0_m = x0_m
        self.feedback = Feedback()
        self.schedule = F.FaultSchedule(faults, period_s)
        self.stall = stall              # consumes host time for an injected overrun
        self.seed = seed
        self._status = DriverStatus(name=self.name)
        self._res = encoder.resolution_m
        self._cmd_buf = bytearray(_COMMAND.length)
        self._reset_link()

    def _reset_link(self) -> None:
        self.safe_cycle = -1            # first cycle, once a fault was injected, with the valve safe
        self._mask = 0
        self._rx_cycle = 0
        self._stall_s = 0.0
        self._cmd_seq = 0
        self._rng = random.Random(self.seed)

    def open(self) -> None:
        self.servo.reset()
        self.schedule.reset()
        self._reset_link()
        self.feedback.seq = -1
        self._deliver()
        self._status.open = True

    @property
    def cycle(self) -> int:
        """Device cycles (loop periods) since open()."""
        return self.servo.steps

    # The device's state, as tests and the session read it.
    @property
    def device_state(self) -> int:
        return self.device.state

    @property
    def device_lock(self) -> bool:
        """The device's hydraulic lock output (asserted outside ENABLED)."""
        return self.device.lock

    @property
    def applied_a(self) -> float:
        return self.device.current_a

    @property
    def watchdog_trips(self) -> int:
        return self.device.watchdog_trips

    @property
    def device_rx_errors(self) -> int:
        return self.device.rx_errors

    @property
    def watchdog_s(self) -> float:
        return self.device.watchdog_s

    def start_disturbance(self, params: DisturbanceParams, t0_s: float) -> None:
        """From device time t0_s on, the water-flow force of `params` (zero before)."""
        self.servo.disturbance = DelayedDisturbance(Disturbance(params, self.period_s), t0_s)

    # -- the world and the link ----------------------------------------------------------
    def _advance(self) -> None:
        """One period of the world (the servo's step), then its sample to the host."""
        servo = self.servo
        cycle = servo.steps
        servo.step()
        if self.safe_cycle < 0 and self.device.state != ENABLED and self.schedule.onset >= 0:
            self.safe_cycle = cycle
        self._deliver()

    def _deliver(self) -> None:
        """The servo's last sample on its way to the host, through this cycle's faults."""
        servo = self.servo
        cycle = servo.steps
        fb = self.feedback
        # the simulator's truth at this sample, whatever reaches the host: the record's
        fb.true_position_m = servo.sample_x_m
        fb.force_n = servo.force_n
        device = self.device
        mask = self.schedule.step(cycle) if self.schedule.events else 0
        self._mask = mask
        if mask or device.injected or device.stalled:
            device.inject(mask)
            device.stalled = bool(mask & F.DSP_STALL)
            if self.schedule.rising & F.OVERRUN:
                self._stall_s = self.schedule.duration_s(F.OVERRUN)
            if mask & _LINK_DROPS_FEEDBACK:
                self._nothing_arrived(cycle)
                return
        frame = servo.feedback()
        if frame == NO_FRAME:
            self._nothing_arrived(cycle)
            return
        if frame == NEW_FRAME:
            counts = device.frame_counts
            if mask & F.CORRUPT:
                got = self._corrupt_feedback()
                if got is None:
                    self._nothing_arrived(cycle)
                    return
                counts = got
            fb.seq += 1
            fb.position_m = counts * self._res if device.frame_valid else math.nan
            fb.device_time_s = device.frame_time_s
            fb.device_faults = device.frame_faults & ~FAULT_SENSOR   # see the module's docstring
        elif fb.seq < 0:                # stale before any frame arrived: nothing to repeat
            self._nothing_arrived(cycle)
            return
        # (a repeated frame: the previous one again, same data and sequence number, just arrived)
        fb.age_s = 0.0
        fb.fresh = True
        self._rx_cycle = cycle
        self._status.frames_rx += 1

    def _nothing_arrived(self, cycle: int) -> None:
        fb = self.feedback
        fb.fresh = False
        fb.age_s = (cycle - self._rx_cycle) * self.period_s

    def _corrupt(self, wire: bytes) -> bytes:
        """1-3 flipped bits; the delimiter is spared, so the receiver still sees one frame."""
        return F.flip_bits(wire, self._rng, 8 * (len(wire) - 1))

    def _decode(self, wire: bytes) -> tuple[int, bytes] | None:
        """Receiver end: the last valid frame of a corrupted wire chunk, or None."""
        good = None
        for part in wire.split(b"\x00"):
            if not part:
                continue
            try:
                good = serial_codec.decode_frame(part)
            except serial_codec.CrcError:
                self._status.crc_errors += 1
            except ProtocolError:
                self._status.decode_errors += 1
        return good

    def _corrupt_feedback(self) -> int | None:
        """The device's frame sent as a serial FEEDBACK frame with bit errors; the count the
        host decodes, None when the frame is lost (a CRC-16 catches every 1-3 bit error)."""
        word = self.device.feedback_word().to_bytes(protocol.FEEDBACK.length, "little")
        got = self._decode(self._corrupt(serial_codec.frame(protocol.CMD_FEEDBACK, word)))
        if got is None or got[0] != protocol.CMD_FEEDBACK:
            return None
        return _FB_POS.raw(int.from_bytes(got[1], "little"))

    def _corrupt_command(self, seq: int, enable: bool, current_a: float) -> None:
        protocol.pack_command(self._cmd_buf, 0, seq, enable, current_a)
        got = self._decode(self._corrupt(serial_codec.frame(protocol.CMD_COMMAND, self._cmd_buf)))
        if got is None or got[0] != protocol.CMD_COMMAND:
            self.device.rx_error()
            return
        w = int.from_bytes(got[1], "little")
        self.device.command(_CMD_SEQ.raw(w), _CMD_EN.raw(w) == 1, _CMD_CUR.value(w), self.servo.time_s)

    # -- host side ---------------------------------------------------------------------
    def read(self) -> Feedback:
        if not self._status.open:
            raise DriverIOError("loopback: read on a closed driver")
        if self._mask & F.LINK_LOSS:
            self._status.last_error = EIO_MESSAGE
            raise DriverIOError(EIO_MESSAGE)
        if self._stall_s > 0.0:     # an injected overrun: the host stalls, the world goes on
            stall_s, self._stall_s = self._stall_s, 0.0
            self.stall(stall_s)
            for _ in range(round(stall_s / self.period_s)):
                self._advance()
        return self.feedback

    def send_command(self, seq: int, enable: bool, current_a: float) -> None:
        """write() with the COMMAND's sequence number `seq` (write() numbers them one up each)."""
        self._cmd_seq = (seq - 1) & _SEQ_MASK
        self.write(current_a, enable)

    def write(self, current_a: float, enable: bool) -> None:
        """The command reaches the device (unless a link fault loses it), then one period of the world."""
        if not self._status.open:
            raise DriverIOError("loopback: write on a closed driver")
        mask = self._mask
        if mask & F.LINK_LOSS:      # the world goes on; the command goes nowhere
            self._advance()
            self._status.last_error = EIO_MESSAGE
            raise DriverIOError(EIO_MESSAGE)
        if not math.isfinite(current_a):
            raise DriverIOError(f"loopback: non-finite current command {current_a}")
        seq = self._cmd_seq = (self._cmd_seq + 1) & _SEQ_MASK
        if not mask & F.TX_DROP:
            if mask & F.CORRUPT:
                self._corrupt_command(seq, enable, current_a)
            else:
                self.device.command(seq, enable, current_a, self.servo.time_s)
        self._status.frames_tx += 1
        self._advance()

    def coast(self, duration_s: float) -> None:
        """Let the world run on without the host (after a run): the device watchdog acts."""
        for _ in range(max(0, math.ceil(duration_s / self.period_s - 1e-9))):
            self._advance()

    def close(self) -> None:
        self._status.open = False

    def status(self) -> DriverStatus:
        ex = self._status.extra
        ex["device_state"] = float(self.device.state)
        ex["device_watchdog_trips"] = float(self.device.watchdog_trips)
        ex["device_rx_errors"] = float(self.device.rx_errors)
        ex["faults_active"] = float(self._mask)
        return self._status
