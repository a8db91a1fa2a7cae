"""The host's side of the wire protocol, shared by the serial and CAN drivers.

Handshake (version, parameters), feedback bookkeeping (sequence, device time,
age, heartbeat) and command sequencing. The message tables it speaks are in
`rtctl.drivers.wire.protocol`; a subclass supplies the transport.
"""

from __future__ import annotations

import math
import time

from rtctl.drivers.base import Driver, DriverError, DriverInitError, DriverIOError, DriverStatus, Feedback
from rtctl.drivers.wire.protocol import (CMD_COMMAND, CMD_FEEDBACK, CMD_FW_VERSION, CMD_HEARTBEAT, CMD_PARAM_READ,
                                    CMD_PARAM_VALUE, CMD_VERSION_REQUEST, COMMAND, FEEDBACK, FW_VERSION,
                                    HEARTBEAT, PARAM_ENCODER_RESOLUTION_M, PARAM_READ, PARAM_SAFE_ACTION,
                                    PARAM_VALUE,
                                    PROTOCOL_VERSION, pack_command)
from rtctl.core.units import MM

_CMD_SEQ = COMMAND.field("seq")

_FB = FEEDBACK
_FB_POS = _FB.field("position")
_FB_SEQ = _FB.field("seq")
_FB_CMD_SEQ = _FB.field("cmd_seq")
_FB_FAULTS = _FB.field("faults")
_FB_TIME = _FB.field("time")
_HB_STATE = HEARTBEAT.field("state")
_HB_LOCK = HEARTBEAT.field("lock")
_HB_FAULTS = HEARTBEAT.field("faults")
_HB_RX_OK = HEARTBEAT.field("rx_ok")
_HB_RX_ERR = HEARTBEAT.field("rx_errors")
_HB_TRIPS = HEARTBEAT.field("watchdog_trips")
_TIME_WRAP = (_FB_TIME.mask + 1)


def _option(cond: bool, what: str) -> None:
    if not cond:
        raise DriverInitError(what)


class ProtocolDriver(Driver):
    """Transport-independent host logic: handshake, feedback bookkeeping, command sequencing.

    A subclass provides `_open_transport`, `_close_transport`, `_send(cmd_id, payload)`
    and `_poll(now_s)`, which drains the transport and calls `_on_message` for every
    valid frame (with its host arrival time on `time.monotonic`).
    """

    name = "protocol"
    OPTION_RANGES = {"resolution_mm": (1e-6, 10.0), "position_offset_mm": (-1e4, 1e4),
                     "open_timeout_s": (1e-3, 60.0)}

    def __init__(self, *, resolution_mm: float | None = None, position_offset_mm: float = 0.0,
                 handshake: bool = True, open_timeout_s: float = 1.0, current_sign: int = 1,
                 position_sign: int = 1) -> None:
        _option(resolution_mm is None or (_is_num(resolution_mm) and resolution_mm > 0),
                f"{self.name}: resolution_mm must be a positive number, got {resolution_mm!r}")
        _option(_is_num(position_offset_mm), f"{self.name}: position_offset_mm must be a number")
        _option(_is_num(open_timeout_s) and open_timeout_s > 0, f"{self.name}: open_timeout_s must be > 0")
        for name, sign in (("current_sign", current_sign), ("position_sign", position_sign)):
            _option(sign in (1, -1) and not isinstance(sign, bool),
                    f"{self.name}: {name} must be 1 or -1, got {sign!r}")
        # the rig's wiring, as `rtctl commission` found it: valve leads, encoder count direction
        self._current_sign = float(current_sign)
        self._position_sign = float(position_sign)
        _option(handshake or resolution_mm is not None,
                f"{self.name}: resolution_mm is required when handshake is off")
        self._resolution_opt_m = None if resolution_mm is None else float(resolution_mm) * MM
        self._offset_m = float(position_offset_mm) * MM
        self._handshake_on = bool(handshake)
        self._open_timeout_s = float(open_timeout_s)
        self.feedback = Feedback()
        self._status = DriverStatus(name=self.name)
        self._cmd = bytearray(COMMAND.length)
        self._tx_time = [0.0] * (_CMD_SEQ.mask + 1)   # send time per command seq, for the RTT
        self._tx_word = [-1] * (_CMD_SEQ.mask + 1)    # the command sent per seq: its echo is no rival
        self._reset_session()

    # -- transport hooks --------------------------------------------------------------
    def _open_transport(self) -> None:
        raise NotImplementedError

    def _close_transport(self) -> None:
        raise NotImplementedError

    def _send(self, cmd_id: int, payload: bytes | bytearray) -> None:
        raise NotImplementedError

    def _poll(self, now_s: float) -> None:
        raise NotImplementedError

    def _describe(self) -> str:
        return self.name

    # -- Driver -----------------------------------------------------------------------
    def _reset_session(self) -> None:
        fb = self.feedback
        fb.position_m = float("nan")
        fb.seq = -1
        fb.device_time_s = 0.0
        fb.age_s = float("inf")
        fb.device_faults = 0
        fb.fresh = False
        self._resolution_m = self._resolution_opt_m or 0.0
        self._fb_rx_s = -math.inf
        self._fb_seq_raw = -1
        self._fb_time_raw = 0
        self._fb_lost = 0
        self._cmd_seq = 0
        self._last_echo = -1
        self.rtt_s = float("nan")
        self.device_state = -1
        self.device_lock = False            # the device's hydraulic lock output (HEARTBEAT.lock)
        self.device_rx_ok = 0
        self.device_rx_errors = 0
        self.device_watchdog_trips = 0
        self.feedback.heartbeat_rx_s = -math.inf   # this device sends heartbeats: none yet
        self.version: tuple[int, int, int, int] | None = None
        self.params: dict[int, float] = {}
        self.foreign_frames = 0
        self.rival_commands = 0     # COMMAND frames to this device that this host did not send

    def open(self) -> None:
        if self._status.open:
            return
        self._reset_session()
        self._open_transport()
        self._status.open = True
        self._status.last_error = ""
        if self._handshake_on:
            try:
                self._handshake()
            except DriverIOError as exc:        # the link failed while opening
                self.close()
                raise DriverInitError(str(exc)) from None
            except DriverError:
                self.close()
                raise

    def _handshake(self) -> None:
        """Ask for the version, the encoder resolution and the safe action (status().extra);
        check the first two against ours."""
        deadline = time.monotonic() + self._open_timeout_s
        next_ask = 0.0
        req = PARAM_READ.encode(param_id=PARAM_ENCODER_RESOLUTION_M)
        req_action = PARAM_READ.encode(param_id=PARAM_SAFE_ACTION)
        while self.version is None or PARAM_ENCODER_RESOLUTION_M not in self.params \
                or PARAM_SAFE_ACTION not in self.params:
            now = time.monotonic()
            if now >= deadline:
                raise DriverInitError(f"{self._describe()}: no answer from the DSP within "
                                      f"{self._open_timeout_s:g} s")
            if now >= next_ask:
                self._send(CMD_VERSION_REQUEST, b"")
                self._send(CMD_PARAM_READ, req)
                self._send(CMD_PARAM_READ, req_action)
                next_ask = now + 0.1
            self._poll(now)
            time.sleep(0.001)
        if self.version[0] != PROTOCOL_VERSION:
            raise DriverInitError(f"{self._describe()}: DSP speaks protocol {self.version[0]}, "
                                  f"this host {PROTOCOL_VERSION}")
        dev_res = self.params[PARAM_ENCODER_RESOLUTION_M]
        if not (math.isfinite(dev_res) and dev_res > 0):
            raise DriverInitError(f"{self._describe()}: DSP reports no encoder resolution")
        if self._resolution_opt_m is not None and \
                abs(dev_res - self._resolution_opt_m) > 1e-6 * self._resolution_opt_m:
            raise DriverInitError(f"{self._describe()}: encoder resolution {dev_res / MM:g} mm on "
                                  f"the DSP, {self._resolution_opt_m / MM:g} mm in the config")
        if self._resolution_opt_m is None:
            self._resolution_m = float(f"{dev_res:.7g}")   # float32 on the wire
        # Open returns with a position in hand, so the first control cycle has one.
        while not math.isfinite(self.feedback.position_m):
            now = time.monotonic()
            if now >= deadline:
                raise DriverInitError(f"{self._describe()}: no feedback from the DSP within "
                                      f"{self._open_timeout_s:g} s")
            self._poll(now)
            time.sleep(0.001)

    def read(self) -> Feedback:
        fb = self.feedback
        if not self._status.open:
            raise DriverIOError(f"{self._describe()}: read on a closed driver")
        now = time.monotonic()
        fb.fresh = False
        self._poll(now)
        if self.rival_commands:
            # two masters on one valve: the device applies whichever command came last
            raise DriverIOError(f"{self._describe()}: another host sends COMMAND frames to this device "
                                f"({self.rival_commands} seen): two masters on one valve")
        fb.age_s = now - self._fb_rx_s if now >= self._fb_rx_s else 0.0
        return fb

    def write(self, current_a: float, enable: bool) -> None:
        if not self._status.open:
            raise DriverIOError(f"{self._describe()}: write on a closed driver")
        seq = (self._cmd_seq + 1) & _CMD_SEQ.mask
        pack_command(self._cmd, 0, seq, enable, current_a * self._current_sign)
        self._cmd_seq = seq
        self._tx_time[seq] = time.monotonic()
        self._tx_word[seq] = int.from_bytes(self._cmd, "little")
        self._send(CMD_COMMAND, self._cmd)
        self._status.frames_tx += 1

    def close(self) -> None:
        if self._status.open:
            self._status.open = False
            try:
                self._close_transport()
            except Exception:  # close never raises
                pass

    def status(self) -> DriverStatus:
        st = self._status
        ex = st.extra
        ex["device_state"] = float(self.device_state)
        ex["device_lock"] = float(self.device_lock)
        ex["device_safe_action"] = float(self.params.get(PARAM_SAFE_ACTION, math.nan))
        ex["device_rx_ok"] = float(self.device_rx_ok)
        ex["device_rx_errors"] = float(self.device_rx_errors)
        ex["device_watchdog_trips"] = float(self.device_watchdog_trips)
        ex["heartbeat_age_s"] = time.monotonic() - self.feedback.heartbeat_rx_s
        ex["rtt_s"] = self.rtt_s
        ex["feedback_lost"] = float(self._fb_lost)
        ex["foreign_frames"] = float(self.foreign_frames)
        ex["rival_commands"] = float(self.rival_commands)
        ex["resolution_m"] = self._resolution_m
        return st

    # -- message handling ---------------------------------------------------------------
    def _on_message(self, cmd_id: int, payload: bytes | bytearray, rx_s: float) -> None:
        """Dispatch one valid frame (already checked by the codec)."""
        w = int.from_bytes(payload, "little")
        self._status.frames_rx += 1
        if cmd_id == CMD_FEEDBACK:
            fb = self.feedback
            seq_raw = _FB_SEQ.raw(w)
            t_raw = _FB_TIME.raw(w)
            if self._fb_seq_raw < 0:
                fb.seq = seq_raw
                fb.device_time_s = t_raw * _FB_TIME.scale
            else:
                d = (seq_raw - self._fb_seq_raw) & _FB_SEQ.mask
                if d == 0:
                    return          # duplicate frame
                self._fb_lost += d - 1
                fb.seq += d
                fb.device_time_s += ((t_raw - self._fb_time_raw) % _TIME_WRAP) * _FB_TIME.scale
            self._fb_seq_raw = seq_raw
            self._fb_time_raw = t_raw
            # Before the handshake has the resolution, a count is no position yet.
            res = self._resolution_m
            fb.position_m = (self._position_sign * _FB_POS.raw(w) * res + self._offset_m if res > 0.0
                             else math.nan)
            fb.device_faults = _FB_FAULTS.raw(w)
            fb.fresh = True
            self._fb_rx_s = rx_s
            echo = _FB_CMD_SEQ.raw(w)
            if echo != self._last_echo:
                self._last_echo = echo
                if self._status.frames_tx:
                    self.rtt_s = rx_s - self._tx_time[echo]
        elif cmd_id == CMD_HEARTBEAT:
            self.device_state = _HB_STATE.raw(w)
            self.device_lock = _HB_LOCK.raw(w) == 1
            self.feedback.device_faults = _HB_FAULTS.raw(w)
            self.device_rx_ok = _HB_RX_OK.raw(w)
            self.device_rx_errors = _HB_RX_ERR.raw(w)
            self.device_watchdog_trips = _HB_TRIPS.raw(w)
            self.feedback.heartbeat_rx_s = rx_s
        elif cmd_id == CMD_FW_VERSION:
            v = FW_VERSION.decode(payload)
            self.version = (int(v["protocol"]), int(v["fw_major"]), int(v["fw_minor"]),
                            int(v["fw_patch"]))
        elif cmd_id == CMD_PARAM_VALUE:
            v = PARAM_VALUE.decode(payload)
            self.params[int(v["param_id"])] = float(v["value"])
        else:           # a host-to-DSP message: this host's own echoed, or another host's
            self._status.frames_rx -= 1
            self.foreign_frames += 1
            if cmd_id == CMD_COMMAND and self._tx_word[_CMD_SEQ.raw(w)] != w:
                self.rival_commands += 1

    @property
    def cmd_seq(self) -> int:
        """Sequence number of the last command sent."""
        return self._cmd_seq

    @property
    def echo_seq(self) -> int:
        """Command sequence number echoed by the newest feedback (-1 before any)."""
        return self._last_echo

    def request_param(self, param_id: int, timeout_s: float = 0.5) -> float:
        """Read a DSP parameter (blocking; not for the cycle). DriverIOError on timeout."""
        self.params.pop(param_id, None)
        payload = PARAM_READ.encode(param_id=param_id)
        deadline = time.monotonic() + timeout_s
        next_ask = 0.0
        while param_id not in self.params:
            now = time.monotonic()
            if now >= deadline:
                raise DriverIOError(f"{self._describe()}: no answer to parameter {param_id}")
            if now >= next_ask:
                self._send(CMD_PARAM_READ, payload)
                next_ask = now + 0.1
            self._poll(now)
            time.sleep(0.001)
        return self.params[param_id]


def _is_num(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
