"""Virtual DSP: the simulated servo behind the real wire protocol, in its own real-time loop.

    python -m rtctl.hil.dsp --transport serial --port pty          # makes a pty, prints its path
    python -m rtctl.hil.dsp --transport serial --port /dev/ttyUSB0 --baud 921600
    python -m rtctl.hil.dsp --transport slcan --port pty           # an slcan adapter on a pty
    python -m rtctl.hil.dsp --transport can --interface socketcan --channel vcan0

The loop runs on absolute deadlines of time.monotonic at `--loop-rate-hz`: it
drains the link, applies the last valid command (zero-order hold), steps the
plant one period, and sends FEEDBACK every 1/feedback-rate and HEARTBEAT every
1/heartbeat-rate. Its watchdog: while ENABLED, no valid new command for
`--watchdog-ms` puts the valve at the safe current, latches FAULT_WATCHDOG and
enters SAFE_FAULT, which only a command with enable = 0 (then enable = 1) leaves.

Events (ready, state changes, exit) are printed as one `dsp: key=value ...` line each.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import random
import signal
import sys
import threading
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rtctl.drivers import can_codec, protocol, serial_codec, slcan_device
from rtctl.drivers.base import (FAULT_END_STOP, FAULT_OVERCURRENT, FAULT_SENSOR, FAULT_WATCHDOG,
                          DriverError, ProtocolError)
from rtctl.drivers.faults import (CORRUPT as F_CORRUPT, DSP_STALL as F_DSP_STALL, FREEZE as F_FREEZE,
                            JUMP as F_JUMP, JUMP_M, LINK_LOSS as F_LINK_LOSS, NAN as F_NAN,
                            RX_DROP as F_RX_DROP, STALE as F_STALE, TX_DROP as F_TX_DROP,
                            FaultSchedule, FaultSpec, parse_fault)
from rtctl.hil.disturbance import Disturbance
from rtctl.hil.encoder import Encoder
from rtctl.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.hil.plant import Plant

FW_VERSION = (0, 1, 0)
# At most this many plant periods are integrated in one tick after a late wake-up.
MAX_CATCH_UP = 50

_FB = protocol.FEEDBACK
_F_POS, _F_SEQ, _F_ECHO, _F_FAULTS, _F_TIME = (
    _FB.field(n) for n in ("position", "seq", "cmd_seq", "faults", "time"))
_HB = protocol.HEARTBEAT
_H_STATE, _H_FAULTS, _H_OK, _H_ERR, _H_TRIPS = (
    _HB.field(n) for n in ("state", "faults", "rx_ok", "rx_errors", "watchdog_trips"))
_C = protocol.COMMAND
_C_SEQ, _C_EN, _C_CUR = (_C.field(n) for n in ("seq", "enable", "current"))


@dataclass(frozen=True, slots=True)
class DspSettings:
    """The DSP's own configuration (its 'firmware' parameters)."""

    node_id: int = 1
    loop_rate_hz: float = 1000.0
    feedback_rate_hz: float = 1000.0
    heartbeat_rate_hz: float = 10.0
    watchdog_s: float = 0.1
    safe_current_a: float = 0.0
    x0_m: float = 0.0


class DspCore:
    """Device logic without I/O or clock: state machine, watchdog, plant, frame schedule.

    `send(cmd_id, payload)` transmits; `receive()` takes valid frames, `tick(now_s)`
    advances the plant to `now_s` and sends what is due.
    """

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, settings: DspSettings,
                 send: Callable[[int, bytes], None], *, disturbance: DisturbanceParams | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        s = settings
        if not (s.loop_rate_hz > 0 and 0 < s.feedback_rate_hz <= s.loop_rate_hz
                and 0 < s.heartbeat_rate_hz <= s.loop_rate_hz and s.watchdog_s > 0):
            raise ValueError("rates must be > 0 and at most the loop rate; watchdog must be > 0")
        self.settings = s
        self.params = plant
        self.encoder_params = encoder
        self.period_s = 1.0 / s.loop_rate_hz
        self._fb_div = max(1, round(s.loop_rate_hz / s.feedback_rate_hz))
        self._hb_div = max(1, round(s.loop_rate_hz / s.heartbeat_rate_hz))
        self.plant = Plant(plant, s.x0_m)
        self.encoder = Encoder(encoder)
        self.disturbance = Disturbance(disturbance or DisturbanceParams(), self.period_s)
        self.send = send
        self.on_event = on_event or (lambda line: None)
        self.state = protocol.STATE_IDLE
        self.latched = 0
        self.live_faults = 0
        self.current_a = s.safe_current_a
        self.rx_ok = 0
        self.rx_errors = 0
        self.watchdog_trips = 0
        self.overruns = 0
        self.repeats = 0
        self.cmd_seq = 0
        self.fb_seq = 0
        self._last_seq = -1
        self._last_cmd_s = -math.inf
        self._t0 = 0.0
        self._k = 0
        self._sample_k = 0
        self._sample_x = s.x0_m
        self._next_fb = 0
        self._next_hb = 0

    @property
    def faults(self) -> int:
        return self.latched | self.live_faults

    @property
    def uptime_s(self) -> float:
        return self._k * self.period_s

    def start(self, now_s: float) -> None:
        self._t0 = now_s
        self._k = 0
        self._next_fb = 1          # the first tick sends both
        self._next_hb = 1
        self.on_event(f"event=start t_mono={now_s:.6f}")

    # -- receive ------------------------------------------------------------------------
    def receive(self, cmd_id: int, payload: bytes, now_s: float) -> None:
        """One valid frame addressed to this node."""
        self.rx_ok += 1
        if cmd_id == protocol.CMD_COMMAND:
            self._command(int.from_bytes(payload, "little"), now_s)
        elif cmd_id == protocol.CMD_VERSION_REQUEST:
            self.send(protocol.CMD_FW_VERSION, protocol.FW_VERSION.encode(
                protocol=protocol.PROTOCOL_VERSION, fw_major=FW_VERSION[0], fw_minor=FW_VERSION[1],
                fw_patch=FW_VERSION[2], uptime=round(self.uptime_s, 3) % 4294967.0))
        elif cmd_id == protocol.CMD_PARAM_READ:
            pid = protocol.PARAM_READ.decode(payload)["param_id"]
            self.send(protocol.CMD_PARAM_VALUE, protocol.PARAM_VALUE.encode(
                param_id=pid, value=self.param(int(pid))))
        # DSP-to-host messages from another DSP on the link are ignored.

    def rx_error(self, n: int = 1) -> None:
        self.rx_errors += n

    def param(self, pid: int) -> float:
        s = self.settings
        return {
            protocol.PARAM_ENCODER_RESOLUTION_M: self.encoder_params.resolution_m,
            protocol.PARAM_WATCHDOG_S: s.watchdog_s,
            protocol.PARAM_FEEDBACK_RATE_HZ: s.loop_rate_hz / self._fb_div,
            protocol.PARAM_HEARTBEAT_RATE_HZ: s.loop_rate_hz / self._hb_div,
            protocol.PARAM_SAFE_CURRENT_A: s.safe_current_a,
            protocol.PARAM_RATED_CURRENT_A: self.params.rated_current_a,
            protocol.PARAM_LOOP_RATE_HZ: s.loop_rate_hz,
            protocol.PARAM_STROKE_M: self.params.stroke_m,
            protocol.PARAM_NODE_ID: float(s.node_id),
        }.get(pid, math.nan)

    def _command(self, w: int, now_s: float) -> None:
        seq = _C_SEQ.raw(w)
        enable = _C_EN.raw(w) == 1
        current = _C_CUR.value(w)
        if seq == self._last_seq:
            self.repeats += 1           # a repeated frame is not a sign of a live host
        else:
            self._last_cmd_s = now_s
        self._last_seq = seq
        self.cmd_seq = seq
        old = self.state
        new = old
        if old == protocol.STATE_SAFE_FAULT:
            if not enable:
                self.latched = 0
                new = protocol.STATE_IDLE
        elif old == protocol.STATE_IDLE:
            if enable:
                new = protocol.STATE_ENABLED
        elif not enable:
            new = protocol.STATE_IDLE
        self.live_faults &= ~FAULT_OVERCURRENT
        if new == protocol.STATE_ENABLED:
            rated = self.params.rated_current_a
            if abs(current) > rated:
                self.live_faults |= FAULT_OVERCURRENT
                current = math.copysign(rated, current)
            self.current_a = current
        else:
            self.current_a = self.settings.safe_current_a
        if new != old:
            reason = "enable" if new == protocol.STATE_ENABLED else (
                "fault_cleared_by_enable=0" if old == protocol.STATE_SAFE_FAULT else "disable")
            self._set_state(new, now_s, reason)

    def _set_state(self, state: int, now_s: float, reason: str) -> None:
        """Enter `state` (current_a already set) and report it."""
        self.state = state
        self.on_event(f"event=state state={protocol.STATE_NAMES[state]} reason={reason} "
                      f"t_mono={now_s:.6f} last_cmd_mono={self._last_cmd_s:.6f} "
                      f"current_a={self.current_a:.6g} faults={self.faults}")

    # -- tick ---------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Watchdog, then integrate the plant up to now_s, then send what is due."""
        if self.state == protocol.STATE_ENABLED and now_s - self._last_cmd_s > self.settings.watchdog_s:
            self.current_a = self.settings.safe_current_a
            self.latched |= FAULT_WATCHDOG
            self.watchdog_trips += 1
            self.live_faults &= ~FAULT_OVERCURRENT
            self._set_state(protocol.STATE_SAFE_FAULT, now_s, "watchdog")
        target = math.floor((now_s - self._t0) / self.period_s + 1e-6) + 1
        steps = target - self._k
        if steps > MAX_CATCH_UP:
            self.overruns += 1
            self._k = target - MAX_CATCH_UP
            steps = MAX_CATCH_UP
        elif steps > 1:
            self.overruns += 1
        dt = self.period_s
        plant = self.plant
        for i in range(steps):
            if i == steps - 1:  # the state at the last tick time <= now_s is what the encoder reads
                self._sample_k = self._k
                self._sample_x = plant.x_m
            force = self.disturbance.force_n(self._k * dt)
            plant.step(self.current_a, force, dt)
            self._k += 1
        if plant.at_end_stop:
            self.live_faults |= FAULT_END_STOP
        else:
            self.live_faults &= ~FAULT_END_STOP
        if self._k >= self._next_fb:
            self._next_fb = max(self._next_fb + self._fb_div, self._k)
            self._send_feedback(now_s)
        if self._k >= self._next_hb:
            self._next_hb = max(self._next_hb + self._hb_div, self._k)
            self.send_heartbeat()

    def _send_feedback(self, now_s: float) -> None:
        counts = self.encoder.sample_counts(self._sample_x)
        # The timestamp is the plant time of the sample, not the wall time of the tick: the host
        # integrates its observers over these intervals, so they must be the plant's.
        t_raw = int(round(self._sample_k * self.period_s / _F_TIME.scale)) & _F_TIME.mask
        w = ((counts & _F_POS.mask) << _F_POS.start | (self.fb_seq & _F_SEQ.mask) << _F_SEQ.start
             | self.cmd_seq << _F_ECHO.start | (self.faults & _F_FAULTS.mask) << _F_FAULTS.start
             | t_raw << _F_TIME.start)
        self.fb_seq = (self.fb_seq + 1) & _F_SEQ.mask
        self.send(protocol.CMD_FEEDBACK, w.to_bytes(_FB.length, "little"))

    def send_heartbeat(self) -> None:
        w = (self.state << _H_STATE.start | (self.faults & 0xFF) << _H_FAULTS.start
             | (self.rx_ok & _H_OK.mask) << _H_OK.start | (self.rx_errors & _H_ERR.mask) << _H_ERR.start
             | (self.watchdog_trips & _H_TRIPS.mask) << _H_TRIPS.start)
        self.send(protocol.CMD_HEARTBEAT, w.to_bytes(_HB.length, "little"))


# --- DSP-side links ---------------------------------------------------------------------

class _WholeFrames:
    """Writes whole frames or none, as a UART with a transmit FIFO does: a frame the OS takes
    only part of is completed before anything else is sent, and a frame that finds that
    remainder still waiting is dropped whole (counted in `tx_dropped`). A reader that is slow
    thus loses frames, never receives a truncated one."""

    tx_dropped = 0
    _pending = b""

    def _raw_write(self, data: bytes) -> int:
        raise NotImplementedError

    def _try(self, data: bytes) -> int:
        try:
            return self._raw_write(data)
        except (BlockingIOError, InterruptedError):
            return 0

    def _flush(self) -> bool:
        """Send what is left of a begun frame; True when nothing is left."""
        if self._pending:
            self._pending = self._pending[self._try(self._pending):]
        return not self._pending

    def write(self, data: bytes) -> None:
        if not self._flush():
            self.tx_dropped += 1
            return
        n = self._try(data)
        if n == 0:
            self.tx_dropped += 1            # a UART does not wait for a reader either
        elif n < len(data):
            self._pending = data[n:]


class _FdPort(_WholeFrames):
    """A non-blocking file descriptor (the master of a pty the DSP made itself)."""

    def __init__(self, fd: int, keep_fd: int | None = None) -> None:
        os.set_blocking(fd, False)
        self.fd = fd
        self._keep = keep_fd    # the slave, held open so the pty stays raw between host sessions
        self.tx_dropped = 0

    def read(self) -> bytes:
        try:
            self._flush()
        except OSError:
            self._pending = b""
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:      # no process has the other end open
                return b""
            raise

    def _raw_write(self, data: bytes) -> int:
        try:
            return os.write(self.fd, data)
        except OSError as exc:
            if isinstance(exc, BlockingIOError):
                raise
            self._pending = b""
            return len(data)                # no reader at all: the frame is gone, not half sent

    def close(self) -> None:
        for fd in (self.fd, self._keep):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass


class _PyserialPort(_WholeFrames):
    """A serial device or pyserial URL, non-blocking both ways."""

    def __init__(self, port: str, baud: int) -> None:
        import serial

        self._ser = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0)
        fd = getattr(self._ser, "fd", None)
        self._fd = fd if isinstance(fd, int) else -1
        self.tx_dropped = 0

    def read(self) -> bytes:
        self._flush()
        n = self._ser.in_waiting
        return self._ser.read(n) if n else b""

    def _raw_write(self, data: bytes) -> int:
        if self._fd >= 0:     # pyserial's non-blocking write spins on EAGAIN
            return os.write(self._fd, data)
        return self._ser.write(data) or 0

    def close(self) -> None:
        self._ser.close()


def open_port(port: str, baud: int) -> tuple[_FdPort | _PyserialPort, str]:
    """(port, path for the host). `pty` makes a pseudo-terminal pair in raw mode."""
    if port == "pty":
        master, slave = os.openpty()
        tty.setraw(slave)
        return _FdPort(master, keep_fd=slave), os.ttyname(slave)
    return _PyserialPort(port, baud), port


class SerialLink:
    """COBS/CRC frames over a byte port."""

    kind = "serial"

    def __init__(self, port: _FdPort | _PyserialPort, path: str) -> None:
        self.port = port
        self.path = path
        self._core: DspCore | None = None
        self._now = 0.0
        self._errors_seen = 0
        self._decoder = serial_codec.FrameDecoder(self._frame)

    def _frame(self, cmd_id: int, payload: bytes) -> None:
        self._core.receive(cmd_id, payload, self._now)

    def poll(self, core: DspCore, now_s: float) -> None:
        self._core = core
        self._now = now_s
        data = self.port.read()
        if data:
            d = self._decoder
            d.feed(data)
            errors = d.crc_errors + d.decode_errors
            if errors != self._errors_seen:
                core.rx_error(errors - self._errors_seen)
                self._errors_seen = errors

    def send(self, cmd_id: int, payload: bytes) -> None:
        self.port.write(serial_codec.frame(cmd_id, payload))

    def close(self) -> None:
        self.port.close()


class SlcanLink:
    """An slcan adapter's device end: CAN frames as ASCII lines over a byte port."""

    kind = "slcan"

    def __init__(self, port: _FdPort | _PyserialPort, path: str, node_id: int) -> None:
        self.port = port
        self.path = path
        self.node_id = node_id
        self._core: DspCore | None = None
        self._now = 0.0
        self.device = slcan_device.SlcanDevice(self._frame)

    def _frame(self, arb: int, data: bytes, extended: bool, remote: bool) -> None:
        try:
            node, cmd_id, payload = can_codec.decode(arb, data, is_extended_id=extended,
                                                     is_remote_frame=remote)
        except ProtocolError:
            if extended or arb >> protocol.NODE_SHIFT == self.node_id:
                self._core.rx_error()
            return
        if node == self.node_id:
            self._core.receive(cmd_id, payload, self._now)

    def poll(self, core: DspCore, now_s: float) -> None:
        self._core = core
        self._now = now_s
        data = self.port.read()
        if data:
            reply = self.device.feed(data)
            if reply:
                self.port.write(reply)

    def send(self, cmd_id: int, payload: bytes) -> None:
        if self.device.is_open:     # a closed adapter forwards nothing
            self.port.write(slcan_device.encode_frame(protocol.can_id(self.node_id, cmd_id), payload))

    def close(self) -> None:
        self.port.close()


class CanLink:
    """A python-can bus (socketcan, virtual, pcan, ...)."""

    kind = "can"

    def __init__(self, interface: str, channel: str, bitrate: int | None, node_id: int) -> None:
        import can

        kwargs = {} if bitrate is None else {"bitrate": bitrate}
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.path = f"{interface}:{channel}"
        self.node_id = node_id
        self._msgs = {m.cmd_id: can.Message(arbitration_id=protocol.can_id(node_id, m.cmd_id),
                                            is_extended_id=False, data=bytearray(m.length))
                      for m in protocol.MESSAGES if m.sender == "DSP"}

    def poll(self, core: DspCore, now_s: float) -> None:
        for _ in range(256):
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if msg.is_error_frame:
                continue
            try:
                node, cmd_id, payload = can_codec.decode(
                    msg.arbitration_id, msg.data, is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd)
            except ProtocolError:
                if msg.arbitration_id >> protocol.NODE_SHIFT == self.node_id:
                    core.rx_error()
                continue
            if node == self.node_id:
                core.receive(cmd_id, payload, now_s)

    def send(self, cmd_id: int, payload: bytes) -> None:
        msg = self._msgs[cmd_id]
        msg.data[:] = payload
        try:
            self.bus.send(msg, timeout=0.0)
        except Exception:  # no ACK / full queue: a DSP drops the frame and goes on
            pass

    def close(self) -> None:
        self.bus.shutdown()


Link = SerialLink | SlcanLink | CanLink


# --- fault injection (rtctl.drivers.faults), for tests and demonstrations -------------------------

class _Discard:
    """Stands in for the core while incoming frames are lost."""

    def receive(self, *args: object) -> None:
        pass

    def rx_error(self, n: int = 1) -> None:
        pass


class _NoisyPort:
    """A byte port that flips 1-3 bits of each chunk while `active` (line noise)."""

    def __init__(self, port: _FdPort | _PyserialPort, rng: random.Random) -> None:
        self.port = port
        self.rng = rng
        self.active = False

    def _noise(self, data: bytes) -> bytes:
        if not (self.active and data):
            return data
        b = bytearray(data)
        for _ in range(self.rng.randint(1, 3)):
            i = self.rng.randrange(8 * len(b))
            b[i >> 3] ^= 1 << (i & 7)
        return bytes(b)

    def read(self) -> bytes:
        return self._noise(self.port.read())

    def write(self, data: bytes) -> None:
        self.port.write(self._noise(data))

    def close(self) -> None:
        self.port.close()


class FaultyLink:
    """A link with the faults of a `rtctl.drivers.faults` schedule, timed from the DSP's first enable.

    Cycle 0 is the DSP period in which the host first enabled the valve, so a spec's
    SECONDS count from the start of control. rx-drop / tx-drop lose the frames to / from
    the host (host's view: rx = feedback it receives); corrupt flips 1-3 bits per chunk
    on a serial or slcan line (a CAN controller drops a frame with a bad CRC, so on a CAN
    bus it loses the frame instead); stale re-sends the previous FEEDBACK frame; freeze,
    jump and nan spoil the encoder reading (nan: an invalid reading, i.e. the most negative
    count with FAULT_SENSOR set, as an encoder error is reported on the wire); link-loss
    closes the port (the host sees EIO) for good; dsp-stall stops the whole DSP loop for
    DURATION. `overrun` is a host-side fault and is refused here.
    """

    def __init__(self, link: Link, core: DspCore, specs: Sequence[FaultSpec], seed: int = 0) -> None:
        for spec in specs:
            if spec.name == "overrun":
                raise ValueError(f"fault {spec}: an overrun is a host-side fault; inject it in the host")
        self.link = link
        self.core = core
        self.kind = link.kind
        self.path = link.path
        self.schedule = FaultSchedule(specs, core.period_s)
        self.rng = random.Random(seed)
        self.noisy: _NoisyPort | None = None
        port = getattr(link, "port", None)
        if port is not None:
            self.noisy = _NoisyPort(port, self.rng)
            link.port = self.noisy
        self._base = -1
        self._dead = False
        self._last_fb: bytes | None = None
        self._frozen: int | None = None
        self._jump: int | None = None
        self._discard = _Discard()
        self._res = core.encoder_params.resolution_m

    def _step(self, now_s: float) -> int:
        core = self.core
        if self._base < 0:
            if core.state != protocol.STATE_ENABLED:
                return 0
            self._base = round(core.uptime_s / core.period_s)
        sched = self.schedule
        old = sched.mask
        mask = sched.step(round(core.uptime_s / core.period_s) - self._base)
        for e in sched.events:
            if sched.rising & e.bit and e.applied_cycle == sched.cycle:
                core.on_event(f"event=inject fault={e.spec.name} cycle={sched.cycle} t_mono={now_s:.6f}")
        ended = old & ~mask
        if ended:
            core.on_event(f"event=inject_end mask={ended} cycle={sched.cycle} t_mono={now_s:.6f}")
        if self.noisy is not None:
            self.noisy.active = bool(mask & F_CORRUPT)
        if sched.rising & F_LINK_LOSS and not self._dead:
            self._dead = True
            self.link.close()
        if sched.rising & F_DSP_STALL:
            time.sleep(sched.duration_s(F_DSP_STALL) if math.isfinite(sched.duration_s(F_DSP_STALL))
                       else 3600.0)
        return mask

    def poll(self, core: DspCore, now_s: float) -> None:
        mask = self._step(now_s)
        if mask & F_DSP_STALL:
            now_s = time.monotonic()    # after the stall: frames are taken at the time they are
        if self._dead:
            return
        if mask & F_TX_DROP or (mask & F_CORRUPT and self.noisy is None):
            self.link.poll(self._discard, now_s)     # type: ignore[arg-type]
        else:
            self.link.poll(core, now_s)

    def send(self, cmd_id: int, payload: bytes) -> None:
        mask = self.schedule.mask
        if self._dead or mask & F_RX_DROP or (mask & F_CORRUPT and self.noisy is None):
            return
        if cmd_id == protocol.CMD_FEEDBACK:
            payload = self._feedback(mask, payload)
        self.link.send(cmd_id, payload)

    def _feedback(self, mask: int, payload: bytes) -> bytes:
        if mask & F_STALE and self._last_fb is not None:
            return self._last_fb
        w = int.from_bytes(payload, "little")
        counts = _F_POS.raw(w)
        # Frozen value and jump offset are taken with the first frame of the fault (the
        # feedback rate may be below the DSP's loop rate).
        if mask & F_FREEZE:
            if self._frozen is None:
                self._frozen = counts
            counts = self._frozen
        else:
            self._frozen = None
        if mask & F_JUMP:
            if self._jump is None:  # towards mid-stroke, so the reading stays inside the stroke
                n = round(JUMP_M / self._res)
                self._jump = -n if self.core.plant.x_m > 0.5 * self.core.params.stroke_m else n
            counts += self._jump
        else:
            self._jump = None
        if mask & F_NAN:
            counts = _F_POS.raw_min
            w |= FAULT_SENSOR << _F_FAULTS.start
        w = (w & ~(_F_POS.mask << _F_POS.start)) | (counts & _F_POS.mask) << _F_POS.start
        out = w.to_bytes(_FB.length, "little")
        self._last_fb = out
        return out

    def close(self) -> None:
        if not self._dead:
            self._dead = True
            self.link.close()


def run(core: DspCore, link: Link, stop: threading.Event, duration_s: float | None = None) -> None:
    """The real-time loop on absolute deadlines; skip-ahead (no burst) after an overrun."""
    core.send = link.send
    period = core.period_s
    clock = time.monotonic
    t0 = clock()
    core.start(t0)
    end = math.inf if duration_s is None else t0 + duration_s
    deadline = t0
    while not stop.is_set():
        now = clock()
        if now >= end:
            break
        link.poll(core, now)
        core.tick(now)
        deadline += period
        now = clock()
        if now > deadline:
            deadline += math.ceil((now - deadline) / period) * period   # skip ahead
        delay = deadline - now
        if delay > 0:
            time.sleep(delay)


# --- command line -----------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m rtctl.hil.dsp", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="rtctl config (plant, encoder, limits, driver): a path or a shipped "
                    "name such as serial-dsp.yaml (rtctl list configs); default the shipped testbed.yaml")
    ap.add_argument("--transport", choices=("serial", "slcan", "can"), required=True)
    ap.add_argument("--port", help="serial/slcan: device path, pyserial URL, or 'pty' to make one")
    ap.add_argument("--baud", type=int, help="serial/slcan baud rate (default: config or 921600)")
    ap.add_argument("--interface", help="can: python-can interface (default: config or socketcan)")
    ap.add_argument("--channel", help="can: python-can channel (vcan0, can0, ...)")
    ap.add_argument("--bitrate", type=int, help="can: bit rate (default: config's)")
    ap.add_argument("--node-id", type=int, help="CAN node id (default: config's driver.node_id or 1)")
    ap.add_argument("--loop-rate-hz", type=float, default=1000.0, help="plant step rate")
    ap.add_argument("--feedback-rate-hz", type=float, help="default: the config's loop.rate_hz")
    ap.add_argument("--heartbeat-rate-hz", type=float, default=10.0)
    ap.add_argument("--watchdog-ms", type=float, default=100.0)
    ap.add_argument("--x0-mm", type=float, default=0.0, help="initial piston position")
    ap.add_argument("--force-n", type=float, default=0.0, help="constant disturbance force")
    ap.add_argument("--duration-s", type=float, help="stop after this long (default: run until signalled)")
    ap.add_argument("--inject", metavar="FAULT@SECONDS[:DURATION]", action="append", default=[],
                    type=_fault_arg, help="inject a fault, SECONDS after the host first enables the "
                    "valve (repeatable; see FaultyLink)")
    ap.add_argument("--fault-seed", type=int, default=0, help="seed of the injected bit errors")
    return ap


def _fault_arg(text: str) -> FaultSpec:
    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def make_core(send: Callable[[int, bytes], None], settings: DspSettings | None = None,
              config_path: str | None = None, **kw: object) -> DspCore:
    """A DspCore with the plant and encoder of an rtctl config (default: testbed.yaml)."""
    from rtctl.config import default_config_path, load_config

    cfg = load_config(config_path or default_config_path())
    s = settings or DspSettings(feedback_rate_hz=min(cfg.loop.rate_hz, 1000.0),
                                safe_current_a=cfg.limits.safe_current_a)
    return DspCore(cfg.plant, cfg.encoder, s, send, **kw)  # type: ignore[arg-type]


def _setup(args: argparse.Namespace) -> tuple[DspCore, Link]:
    from rtctl.config import default_config_path, load_config

    cfg = load_config(args.config or default_config_path())
    opts = dict(cfg.driver.options)
    node_id = args.node_id if args.node_id is not None else int(opts.get("node_id", 1))
    settings = DspSettings(
        node_id=node_id, loop_rate_hz=args.loop_rate_hz,
        feedback_rate_hz=args.feedback_rate_hz or min(cfg.loop.rate_hz, args.loop_rate_hz),
        heartbeat_rate_hz=args.heartbeat_rate_hz, watchdog_s=args.watchdog_ms * 1e-3,
        safe_current_a=cfg.limits.safe_current_a, x0_m=args.x0_mm * 1e-3)
    if args.transport == "can":
        channel = args.channel or opts.get("channel")
        if not channel:
            raise ValueError("--channel is required for --transport can")
        link: Link = CanLink(args.interface or str(opts.get("interface", "socketcan")), str(channel),
                             args.bitrate or opts.get("bitrate"), node_id)
    else:
        if not args.port:
            raise ValueError(f"--port is required for --transport {args.transport}")
        port, path = open_port(args.port, args.baud or int(opts.get("baud", 921600)))
        link = SerialLink(port, path) if args.transport == "serial" else SlcanLink(port, path, node_id)
    core = DspCore(cfg.plant, cfg.encoder, settings, link.send,
                   disturbance=DisturbanceParams(constant_n=args.force_n), on_event=_print_event)
    if args.inject:
        try:
            link = FaultyLink(link, core, args.inject, args.fault_seed)
        except ValueError:
            link.close()
            raise
    return core, link


def _print_event(line: str) -> None:
    print(f"dsp: {line}", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        core, link = _setup(args)
    except Exception as exc:  # config, port or bus errors: one line, no traceback
        text = str(exc).strip().splitlines()
        print(f"dsp: error: {text[0] if text else type(exc).__name__}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    s = core.settings
    _print_event(f"event=ready transport={link.kind} port={link.path} node={s.node_id} "
                 f"loop_hz={s.loop_rate_hz:g} feedback_hz={core.param(protocol.PARAM_FEEDBACK_RATE_HZ):g} "
                 f"heartbeat_hz={core.param(protocol.PARAM_HEARTBEAT_RATE_HZ):g} "
                 f"watchdog_s={s.watchdog_s:g}")
    code = 0
    try:
        run(core, link, stop, args.duration_s)
    except (OSError, DriverError, ValueError) as exc:
        text = str(exc).strip().splitlines()
        print(f"dsp: error: {text[0] if text else type(exc).__name__}", file=sys.stderr)
        code = 1
    finally:
        link.close()
    _print_event(f"event=exit rx_ok={core.rx_ok} rx_errors={core.rx_errors} "
                 f"watchdog_trips={core.watchdog_trips} overruns={core.overruns}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
