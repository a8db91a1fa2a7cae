"""Loopback driver: the simulated plant in the driver's slot, advanced in lockstep.

Each `write()` holds the current over one loop period and integrates the plant across
it; the next `read()` returns the encoder sample taken at the end of that period. A run
is therefore deterministic and as fast as the host computes it.

The device end behaves like the virtual DSP (`rtctl.hil.dsp`): a command with enable = 0 puts
the valve at the safe current; while enabled, no command for `watchdog_s` puts it there
too and latches FAULT_WATCHDOG until a command with enable = 0. Faults scheduled with
`faults=` (rtctl.drivers.faults) are injected at whole device cycles: cycle c is the period
that starts with sample c, so a fault at cycle c spoils the sample the host reads in
its cycle c (or the command it writes then). A cycle without an active fault allocates
nothing; corrupted frames are really encoded, damaged and decoded (serial codec).
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence

from rtctl.drivers import faults as F
from rtctl.drivers import protocol, serial_codec
from rtctl.drivers.base import (FAULT_END_STOP, FAULT_WATCHDOG, Driver, DriverIOError, DriverStatus,
                          Feedback, ProtocolError)
from rtctl.drivers.base import DriverCapabilities
from rtctl.hil.disturbance import Disturbance
from rtctl.hil.dsp import DspSettings
from rtctl.hil.encoder import Encoder
from rtctl.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.hil.plant import Plant

IDLE, ENABLED, SAFE_FAULT = protocol.STATE_IDLE, protocol.STATE_ENABLED, protocol.STATE_SAFE_FAULT
_NO_FEEDBACK = F.LINK_LOSS | F.RX_DROP | F.DSP_STALL
_NO_COMMAND = F.TX_DROP | F.DSP_STALL
_FB = protocol.FEEDBACK
_FB_POS, _FB_SEQ, _FB_ECHO, _FB_FAULTS, _FB_TIME = (
    _FB.field(n) for n in ("position", "seq", "cmd_seq", "faults", "time"))
_CMD_EN, _CMD_CUR = protocol.COMMAND.field("enable"), protocol.COMMAND.field("current")
EIO_MESSAGE = "loopback: [Errno 5] Input/output error (link lost)"


class LoopbackDriver(Driver):
    """The simulated water-jet servo, stepped by one `period_s` per command."""

    name = "loopback"
    capabilities = DriverCapabilities(lockstep=True, truth=True)

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, period_s: float,
                 disturbance: DisturbanceParams | None = None, x0_m: float = 0.0, *,
                 faults: Sequence[F.FaultSpec] = (), safe_current_a: float = 0.0,
                 watchdog_s: float = DspSettings().watchdog_s,
                 stall: Callable[[float], None] = time.sleep, seed: int = 0) -> None:
        if not watchdog_s > 0.0:
            raise ValueError("watchdog_s must be > 0")
        self.params = plant
        self.period_s = period_s
        self.x0_m = x0_m
        self.plant = Plant(plant, x0_m, period_s=period_s)
        self.encoder = Encoder(encoder)
        self.disturbance = Disturbance(disturbance or DisturbanceParams(), period_s)
        self.feedback = Feedback()
        self.schedule = F.FaultSchedule(faults, period_s)
        self.safe_current_a = safe_current_a
        self.watchdog_s = watchdog_s
        self.stall = stall              # consumes host time for an injected overrun
        self.seed = seed
        self._status = DriverStatus(name=self.name)
        self._res = encoder.resolution_m
        self._cmd_buf = bytearray(protocol.COMMAND.length)
        self._t_s = 0.0
        self._seq = 0
        self._force_n = 0.0
        self._x_sampled_m = x0_m
        self._truth = (x0_m, 0.0)
        self._reset_device()

    def _reset_device(self) -> None:
        self.device_state = IDLE
        self.latched = 0
        self.applied_a = self.safe_current_a
        self.watchdog_trips = 0
        self.device_rx_errors = 0
        self.safe_cycle = -1            # first cycle, once a fault was injected, with the valve safe
        self._since_cmd = 0
        self._mask = 0
        self._rx_cycle = 0
        self._frozen_counts = 0
        self._jump_counts = 0
        self._stall_s = 0.0
        self._cmd_seq = 0
        self._rng = random.Random(self.seed)

    def open(self) -> None:
        self.plant.reset(self.x0_m)
        self.encoder.reset()
        self.disturbance.reset()
        self.schedule.reset()
        self._reset_device()
        self._t_s = 0.0
        self._seq = 0
        self.feedback.seq = -1
        self._force_n = self.disturbance.force_n(0.0)
        self._sample()
        self._status.open = True

    @property
    def cycle(self) -> int:
        """Device cycles (loop periods) since open()."""
        return self._seq

    # -- device side -------------------------------------------------------------------
    def _sample(self) -> None:
        """The encoder sample at the end of the period, as it reaches the host."""
        fb = self.feedback
        cycle = self._seq
        mask = self.schedule.step(cycle) if self.schedule.events else 0
        self._mask = mask
        x = self.plant.x_m
        self._x_sampled_m = x
        counts = self.encoder.sample_counts(x)
        if mask:
            if self.schedule.rising & F.OVERRUN:
                self._stall_s = self.schedule.duration_s(F.OVERRUN)
            if mask & F.STALE and fb.seq >= 0 and not mask & _NO_FEEDBACK:
                # The previous frame again: same data, same sequence number, just arrived.
                fb.fresh = True
                fb.age_s = 0.0
                self._rx_cycle = cycle
                self._status.frames_rx += 1
                return
            got = None if mask & _NO_FEEDBACK else self._faulty_counts(mask, counts)
            if got is None:         # nothing arrived this period
                fb.fresh = False
                fb.age_s = (cycle - self._rx_cycle) * self.period_s
                return
            counts = got
        else:
            fb.seq += 1
        fb.position_m = math.nan if mask & F.NAN else counts * self._res
        fb.device_time_s = self._t_s
        fb.age_s = 0.0
        fb.device_faults = (FAULT_END_STOP if self.plant.at_end_stop else 0) | self.latched
        fb.fresh = True
        self._rx_cycle = cycle
        self._status.frames_rx += 1

    def _faulty_counts(self, mask: int, counts: int) -> int | None:
        """Freeze, jump and corruption of a sample that is sent; None when the host gets nothing.

        Advances the feedback sequence number for a frame that arrives.
        """
        fb = self.feedback
        rising = self.schedule.rising
        if rising & F.FREEZE:
            y = fb.position_m
            self._frozen_counts = round(y / self._res) if math.isfinite(y) else counts
        if mask & F.FREEZE:
            counts = self._frozen_counts
        if rising & F.JUMP:         # towards mid-stroke, so the reading stays inside the stroke
            n = round(F.JUMP_M / self._res)
            self._jump_counts = -n if self._x_sampled_m > 0.5 * self.params.stroke_m else n
        if mask & F.JUMP:
            counts += self._jump_counts
        if mask & F.CORRUPT:
            return self._corrupt_feedback(counts)
        fb.seq += 1
        return counts

    def _corrupt(self, wire: bytes) -> bytes:
        """1-3 flipped bits: what line noise does to a frame (CRC-16 detects every such error)."""
        b = bytearray(wire)
        n_bits = 8 * (len(b) - 1)   # the delimiter is spared: the receiver still sees one frame
        for _ in range(self._rng.randint(1, 3)):
            i = self._rng.randrange(n_bits)
            b[i >> 3] ^= 1 << (i & 7)
        return bytes(b)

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

    def _corrupt_feedback(self, counts: int) -> int | None:
        """Send the sample as a serial FEEDBACK frame with bit errors; the count the host decodes."""
        fb = self.feedback
        seq_raw = (fb.seq + 1) & _FB_SEQ.mask
        t_raw = int(self._t_s / _FB_TIME.scale) & _FB_TIME.mask
        w = ((counts & _FB_POS.mask) << _FB_POS.start | seq_raw << _FB_SEQ.start
             | (self._cmd_seq & _FB_ECHO.mask) << _FB_ECHO.start
             | (self.latched & _FB_FAULTS.mask) << _FB_FAULTS.start | t_raw << _FB_TIME.start)
        got = self._decode(self._corrupt(serial_codec.frame(protocol.CMD_FEEDBACK,
                                                            w.to_bytes(_FB.length, "little"))))
        if got is None or got[0] != protocol.CMD_FEEDBACK:
            return None
        # An undetected error (impossible with 1-3 bit flips) is handled as a real host would.
        rw = int.from_bytes(got[1], "little")
        d = (_FB_SEQ.raw(rw) - (fb.seq & _FB_SEQ.mask)) & _FB_SEQ.mask
        if d == 0:
            return None             # a duplicate, dropped as ProtocolDriver does
        fb.seq += d
        return _FB_POS.raw(rw)

    def _command(self, current_a: float, enable: bool) -> None:
        """A command reaches the device: the DSP's state machine."""
        state = self.device_state
        if state == SAFE_FAULT:
            if not enable:
                self.latched = 0
                state = IDLE
        elif state == IDLE:
            if enable:
                state = ENABLED
        elif not enable:
            state = IDLE
        self.device_state = state
        self.applied_a = current_a if state == ENABLED else self.safe_current_a
        self._since_cmd = 0

    def _corrupt_command(self, current_a: float, enable: bool) -> None:
        self._cmd_seq = (self._cmd_seq + 1) & 0xFF
        protocol.pack_command(self._cmd_buf, 0, self._cmd_seq, enable, current_a)
        got = self._decode(self._corrupt(serial_codec.frame(protocol.CMD_COMMAND, self._cmd_buf)))
        if got is None or got[0] != protocol.CMD_COMMAND:
            self.device_rx_errors += 1
            return
        w = int.from_bytes(got[1], "little")
        self._command(_CMD_CUR.value(w), _CMD_EN.raw(w) == 1)

    def _advance(self) -> None:
        """One period of the world: device watchdog, plant step, new sample."""
        if self.device_state == ENABLED and not self._mask & F.DSP_STALL \
                and self._since_cmd * self.period_s > self.watchdog_s + 1e-12:
            self.device_state = SAFE_FAULT
            self.latched |= FAULT_WATCHDOG
            self.applied_a = self.safe_current_a
            self.watchdog_trips += 1
        if self.safe_cycle < 0 and self.device_state != ENABLED and self.schedule.onset >= 0:
            self.safe_cycle = self._seq
        self._truth = (self._x_sampled_m, self._force_n)
        self.plant.step(self.applied_a, self._force_n, self.period_s)
        self._t_s += self.period_s
        self._seq += 1
        self._since_cmd += 1
        self._force_n = self.disturbance.force_n(self._t_s)
        self._sample()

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

    def write(self, current_a: float, enable: bool) -> None:
        if not self._status.open:
            raise DriverIOError("loopback: write on a closed driver")
        mask = self._mask
        if mask & F.LINK_LOSS:      # the world goes on; the command goes nowhere
            self._advance()
            self._status.last_error = EIO_MESSAGE
            raise DriverIOError(EIO_MESSAGE)
        if not math.isfinite(current_a):
            raise DriverIOError(f"loopback: non-finite current command {current_a}")
        if not mask & _NO_COMMAND:
            if mask & F.CORRUPT:
                self._corrupt_command(current_a, enable)
            else:
                self._cmd_seq = (self._cmd_seq + 1) & 0xFF
                self._command(current_a, enable)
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
        ex["device_state"] = float(self.device_state)
        ex["device_watchdog_trips"] = float(self.watchdog_trips)
        ex["device_rx_errors"] = float(self.device_rx_errors)
        ex["faults_active"] = float(self._mask)
        return self._status

    def truth(self) -> tuple[float, float]:
        """True position (m) when the last command's feedback was sampled, and the force (N) held over its period."""
        return self._truth
