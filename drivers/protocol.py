"""The wire protocol between the host and the DSP board: one source of truth.

Every message is a list of bit fields in a little-endian ("Intel", DBC `@1`)
payload of at most 8 bytes, so the same payload rides in a classic CAN frame
(`can_codec`) and in a COBS/CRC serial frame (`serial_codec`). Scaling, ranges
and units live here only; `configs/rtctl.dbc` is generated from these tables
(`python -m rtctl.drivers.can_codec --write-dbc configs/rtctl.dbc`) and a test checks
that the shipped file matches. docs/protocol.md describes the same in prose.
The last section, `ProtocolDriver`, is the host's side of the protocol shared by
the serial and CAN drivers (handshake, feedback bookkeeping, command sequencing).

Physical value = raw * scale + offset.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from rtctl.drivers.base import (Driver, DriverError, DriverInitError, DriverIOError, DriverStatus, Feedback,
                          ProtocolError)

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 8

# CAN arbitration id = node_id << NODE_SHIFT | cmd_id (11-bit standard id, as the ODrive protocol).
NODE_SHIFT = 5
CMD_MASK = (1 << NODE_SHIFT) - 1
MAX_NODE_ID = (1 << (11 - NODE_SHIFT)) - 1   # 63
DEFAULT_NODE_ID = 1   # the shipped configs' and the virtual DSP's node; the shipped DBC's

# Command ids (lower id = higher CAN priority).
CMD_COMMAND = 0x01
CMD_FEEDBACK = 0x02
CMD_HEARTBEAT = 0x03
CMD_VERSION_REQUEST = 0x04
CMD_FW_VERSION = 0x05
CMD_PARAM_READ = 0x06
CMD_PARAM_VALUE = 0x07

# COMMAND.flags bits.
FLAG_ENABLE = 1 << 0

# HEARTBEAT.state values.
STATE_IDLE = 0          # valve at the safe current, waiting for enable
STATE_ENABLED = 1       # valve follows COMMAND.current
STATE_SAFE_FAULT = 2    # watchdog tripped: valve at the safe current until an enable edge
STATE_NAMES = {STATE_IDLE: "IDLE", STATE_ENABLED: "ENABLED", STATE_SAFE_FAULT: "SAFE_FAULT"}

# PARAM_READ / PARAM_VALUE parameter ids (value always in SI units, float32).
PARAM_ENCODER_RESOLUTION_M = 1
PARAM_WATCHDOG_S = 2
PARAM_FEEDBACK_RATE_HZ = 3
PARAM_HEARTBEAT_RATE_HZ = 4
PARAM_SAFE_CURRENT_A = 5
PARAM_RATED_CURRENT_A = 6
PARAM_LOOP_RATE_HZ = 7
PARAM_STROKE_M = 8
PARAM_NODE_ID = 9
PARAM_NAMES = {
    PARAM_ENCODER_RESOLUTION_M: "encoder_resolution_m",
    PARAM_WATCHDOG_S: "watchdog_s",
    PARAM_FEEDBACK_RATE_HZ: "feedback_rate_hz",
    PARAM_HEARTBEAT_RATE_HZ: "heartbeat_rate_hz",
    PARAM_SAFE_CURRENT_A: "safe_current_a",
    PARAM_RATED_CURRENT_A: "rated_current_a",
    PARAM_LOOP_RATE_HZ: "loop_rate_hz",
    PARAM_STROKE_M: "stroke_m",
    PARAM_NODE_ID: "node_id",
}

# The only NaN a float field may carry on the wire ("unknown parameter").
_CANONICAL_NAN = 0x7FC00000
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


def _clean(x: float) -> float:
    """x without the binary noise of raw * scale (0.65535, not 0.6553500000000001)."""
    return float(f"{x:.12g}")


@dataclass(frozen=True, slots=True)
class Field:
    """One signal: `length` bits from bit `start` of the little-endian payload."""

    name: str
    start: int
    length: int
    signed: bool = False
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""
    is_float: bool = False          # IEEE-754 float32 (length 32)
    max_raw: int | None = None      # tighter valid range than the bit width allows
    choices: Mapping[int, str] | None = None
    comment: str = ""

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        if self.max_raw is not None:
            return self.max_raw
        if self.choices:
            return max(self.choices)
        return (1 << (self.length - 1)) - 1 if self.signed else self.mask

    @property
    def minimum(self) -> float:
        """Smallest physical value the field can carry."""
        return -math.inf if self.is_float else _clean(self.raw_min * self.scale + self.offset)

    @property
    def maximum(self) -> float:
        return math.inf if self.is_float else _clean(self.raw_max * self.scale + self.offset)

    def raw(self, word: int) -> int:
        """The raw (sign-extended) integer of this field in a payload word."""
        v = (word >> self.start) & self.mask
        if self.signed and v >> (self.length - 1):
            v -= 1 << self.length
        return v

    def value(self, word: int) -> float:
        """Physical value of this field in a payload word (an int for unscaled fields)."""
        if self.is_float:
            return _F32.unpack(_U32.pack((word >> self.start) & 0xFFFFFFFF))[0]
        if self.scale == 1.0 and self.offset == 0.0:
            return self.raw(word)
        return self.raw(word) * self.scale + self.offset

    def to_raw(self, value: float) -> int:
        """Raw integer for a physical value; ProtocolError if it is not representable."""
        if self.is_float:
            if math.isnan(value):
                return _CANONICAL_NAN
            try:
                return _U32.unpack(_F32.pack(value))[0]
            except OverflowError:
                raise ProtocolError(f"{self.name}: {value!r} does not fit a float32") from None
        if not math.isfinite(value):
            raise ProtocolError(f"{self.name}: {value!r} is not a finite number")
        r = round((value - self.offset) / self.scale)
        if not self.raw_min <= r <= self.raw_max:
            raise ProtocolError(f"{self.name}: {value:g} outside [{self.minimum:g}, {self.maximum:g}]"
                                f" {self.unit}".rstrip())
        return r

    def check(self, word: int) -> None:
        """ProtocolError unless the field's bits hold a valid value."""
        if self.is_float:
            bits = (word >> self.start) & 0xFFFFFFFF
            if (bits >> 23) & 0xFF == 0xFF and bits != _CANONICAL_NAN:
                raise ProtocolError(f"{self.name}: infinite or non-canonical NaN float")
            return
        r = self.raw(word)
        if r > self.raw_max or (self.choices is not None and r not in self.choices):
            raise ProtocolError(f"{self.name}: invalid value {r}")


@dataclass(frozen=True, slots=True)
class Message:
    """A message: id, sender, fixed length and its fields."""

    name: str
    cmd_id: int
    sender: str                 # "HOST" or "DSP"
    length: int                 # payload bytes (= CAN DLC)
    fields: tuple[Field, ...]
    comment: str = ""
    cycle_time_ms: int = 0      # nominal period for cyclic messages (0: on event/request)
    used_bits: int = field(default=0, init=False, compare=False, repr=False)
    _by_name: dict[str, Field] = field(default_factory=dict, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        used = 0
        for f in self.fields:
            bits = f.mask << f.start
            if used & bits or f.start + f.length > 8 * self.length:
                raise ValueError(f"{self.name}.{f.name}: overlapping or out of the payload")
            used |= bits
            self._by_name[f.name] = f
        object.__setattr__(self, "used_bits", used)

    def field(self, name: str) -> Field:
        return self._by_name[name]

    def word(self, payload: bytes | bytearray | memoryview) -> int:
        """Validate length, reserved bits and every field; return the payload as an int."""
        if len(payload) != self.length:
            raise ProtocolError(f"{self.name}: payload of {len(payload)} bytes, expected {self.length}")
        w = int.from_bytes(payload, "little")
        if w & ~self.used_bits:
            raise ProtocolError(f"{self.name}: reserved bits set")
        for f in self.fields:
            f.check(w)
        return w

    def decode(self, payload: bytes | bytearray | memoryview) -> dict[str, float]:
        """Physical values of a validated payload (not for the cycle: allocates a dict)."""
        w = self.word(payload)
        return {f.name: f.value(w) for f in self.fields}

    def encode(self, values: Mapping[str, float] | None = None, **kw: float) -> bytes:
        """Payload from physical values; a missing field is 0. ProtocolError if out of range."""
        vals = dict(values or {}, **kw)
        unknown = set(vals) - set(self._by_name)
        if unknown:
            raise ProtocolError(f"{self.name}: unknown fields {sorted(unknown)}")
        w = 0
        for f in self.fields:
            r = f.to_raw(float(vals.get(f.name, 0.0)))
            if f.choices is not None and r not in f.choices:
                raise ProtocolError(f"{self.name}.{f.name}: invalid value {r}")
            w |= (r & f.mask) << f.start
        return w.to_bytes(self.length, "little")


def _u(name: str, start: int, length: int, **kw: object) -> Field:
    return Field(name, start, length, **kw)  # type: ignore[arg-type]


COMMAND = Message(
    "COMMAND", CMD_COMMAND, "HOST", 6, (
        _u("seq", 0, 8, comment="increments by 1 per command; a repeat does not feed the watchdog"),
        _u("enable", 8, 1, comment="1: follow current; 0: safe current, and clears a latched fault"),
        _u("current", 16, 32, signed=True, scale=1e-9, unit="A", comment="valve current"),
    ), comment="Valve-current set-point, sent by the host every control period.")

FEEDBACK = Message(
    "FEEDBACK", CMD_FEEDBACK, "DSP", 8, (
        _u("position", 0, 24, signed=True, unit="counts", comment="encoder position"),
        _u("seq", 24, 8, comment="increments by 1 per feedback frame"),
        _u("cmd_seq", 32, 8, comment="seq of the last COMMAND applied"),
        _u("faults", 40, 8, comment="fault bits, as in the heartbeat"),
        _u("time", 48, 16, scale=1e-5, unit="s", comment="DSP time of the encoder sample, wraps at 0.65536 s"),
    ), comment="Encoder sample, sent at the feedback rate.", cycle_time_ms=1)

HEARTBEAT = Message(
    "HEARTBEAT", CMD_HEARTBEAT, "DSP", 8, (
        _u("state", 0, 8, choices=STATE_NAMES),
        _u("faults", 8, 8, comment="bit0 watchdog (latched), bit1 end stop, bit2 sensor, bit3 overcurrent"),
        _u("rx_ok", 16, 16, comment="valid frames received, wraps"),
        _u("rx_errors", 32, 16, comment="frames rejected (CRC or malformed), wraps"),
        _u("watchdog_trips", 48, 16, comment="watchdog trips since power-up, wraps"),
    ), comment="DSP state and counters, sent at the heartbeat rate.", cycle_time_ms=100)

VERSION_REQUEST = Message(
    "VERSION_REQUEST", CMD_VERSION_REQUEST, "HOST", 0, (), comment="Request a FW_VERSION frame.")

FW_VERSION = Message(
    "FW_VERSION", CMD_FW_VERSION, "DSP", 8, (
        _u("protocol", 0, 8, comment="PROTOCOL_VERSION the DSP speaks"),
        _u("fw_major", 8, 8),
        _u("fw_minor", 16, 8),
        _u("fw_patch", 24, 8),
        _u("uptime", 32, 32, scale=1e-3, unit="s", comment="time since DSP start"),
    ), comment="Answer to VERSION_REQUEST.")

PARAM_READ = Message(
    "PARAM_READ", CMD_PARAM_READ, "HOST", 2, (
        _u("param_id", 0, 16, choices=PARAM_NAMES),
    ), comment="Request a PARAM_VALUE frame.")

PARAM_VALUE = Message(
    "PARAM_VALUE", CMD_PARAM_VALUE, "DSP", 6, (
        _u("param_id", 0, 16, comment="as requested; unknown ids answer NaN"),
        _u("value", 16, 32, is_float=True, comment="SI units; NaN for an unknown parameter"),
    ), comment="Answer to PARAM_READ.")

MESSAGES: tuple[Message, ...] = (COMMAND, FEEDBACK, HEARTBEAT, VERSION_REQUEST, FW_VERSION,
                                 PARAM_READ, PARAM_VALUE)
BY_ID: dict[int, Message] = {m.cmd_id: m for m in MESSAGES}
BY_NAME: dict[str, Message] = {m.name: m for m in MESSAGES}


def message(cmd_id: int) -> Message:
    """The message with this command id; ProtocolError if unknown."""
    m = BY_ID.get(cmd_id)
    if m is None:
        raise ProtocolError(f"unknown command id 0x{cmd_id:02x}")
    return m


def check(cmd_id: int, payload: bytes | bytearray | memoryview) -> int:
    """Validate a payload; return it as a little-endian int (ProtocolError if invalid)."""
    return message(cmd_id).word(payload)


def can_id(node_id: int, cmd_id: int) -> int:
    """11-bit arbitration id for a node and command."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ProtocolError(f"node id {node_id} outside 0..{MAX_NODE_ID}")
    return node_id << NODE_SHIFT | cmd_id


def split_can_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit arbitration id."""
    return arbitration_id >> NODE_SHIFT, arbitration_id & CMD_MASK


# --- cycle helpers: no dict, list or string allocation --------------------------------

_CMD_SEQ = COMMAND.field("seq")
_CMD_CURRENT = COMMAND.field("current")
_CMD_ENABLE = COMMAND.field("enable")


def pack_command(buf: bytearray, offset: int, seq: int, enable: bool, current_a: float) -> None:
    """Write a COMMAND payload into buf[offset:offset+6]; ProtocolError if current is not encodable."""
    w = ((seq & _CMD_SEQ.mask) << _CMD_SEQ.start
         | (_CMD_ENABLE.mask if enable else 0) << _CMD_ENABLE.start
         | (_CMD_CURRENT.to_raw(current_a) & _CMD_CURRENT.mask) << _CMD_CURRENT.start)
    buf[offset:offset + COMMAND.length] = w.to_bytes(COMMAND.length, "little")


# --- the host side of the protocol, shared by the serial and CAN drivers ---------------

_FB = FEEDBACK
_FB_POS = _FB.field("position")
_FB_SEQ = _FB.field("seq")
_FB_CMD_SEQ = _FB.field("cmd_seq")
_FB_FAULTS = _FB.field("faults")
_FB_TIME = _FB.field("time")
_HB_STATE = HEARTBEAT.field("state")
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
                 handshake: bool = True, open_timeout_s: float = 1.0) -> None:
        _option(resolution_mm is None or (_is_num(resolution_mm) and resolution_mm > 0),
                f"{self.name}: resolution_mm must be a positive number, got {resolution_mm!r}")
        _option(_is_num(position_offset_mm), f"{self.name}: position_offset_mm must be a number")
        _option(_is_num(open_timeout_s) and open_timeout_s > 0, f"{self.name}: open_timeout_s must be > 0")
        _option(handshake or resolution_mm is not None,
                f"{self.name}: resolution_mm is required when handshake is off")
        self._resolution_opt_m = None if resolution_mm is None else float(resolution_mm) * 1e-3
        self._offset_m = float(position_offset_mm) * 1e-3
        self._handshake_on = bool(handshake)
        self._open_timeout_s = float(open_timeout_s)
        self.feedback = Feedback()
        self._status = DriverStatus(name=self.name)
        self._cmd = bytearray(COMMAND.length)
        self._tx_time = [0.0] * (_CMD_SEQ.mask + 1)   # send time per command seq, for the RTT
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
        self.device_rx_ok = 0
        self.device_rx_errors = 0
        self.device_watchdog_trips = 0
        self._hb_rx_s = -math.inf
        self.version: tuple[int, int, int, int] | None = None
        self.params: dict[int, float] = {}
        self.foreign_frames = 0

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
        """Ask for the version and the encoder resolution; check them against ours."""
        deadline = time.monotonic() + self._open_timeout_s
        next_ask = 0.0
        req = PARAM_READ.encode(param_id=PARAM_ENCODER_RESOLUTION_M)
        while self.version is None or PARAM_ENCODER_RESOLUTION_M not in self.params:
            now = time.monotonic()
            if now >= deadline:
                raise DriverInitError(f"{self._describe()}: no answer from the DSP within "
                                      f"{self._open_timeout_s:g} s")
            if now >= next_ask:
                self._send(CMD_VERSION_REQUEST, b"")
                self._send(CMD_PARAM_READ, req)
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
            raise DriverInitError(f"{self._describe()}: encoder resolution {dev_res * 1e3:g} mm on "
                                  f"the DSP, {self._resolution_opt_m * 1e3:g} mm in the config")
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
        fb.age_s = now - self._fb_rx_s if now >= self._fb_rx_s else 0.0
        return fb

    def write(self, current_a: float, enable: bool) -> None:
        if not self._status.open:
            raise DriverIOError(f"{self._describe()}: write on a closed driver")
        seq = (self._cmd_seq + 1) & _CMD_SEQ.mask
        pack_command(self._cmd, 0, seq, enable, current_a)
        self._cmd_seq = seq
        self._tx_time[seq] = time.monotonic()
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
        ex["device_rx_ok"] = float(self.device_rx_ok)
        ex["device_rx_errors"] = float(self.device_rx_errors)
        ex["device_watchdog_trips"] = float(self.device_watchdog_trips)
        ex["heartbeat_age_s"] = time.monotonic() - self._hb_rx_s
        ex["rtt_s"] = self.rtt_s
        ex["feedback_lost"] = float(self._fb_lost)
        ex["foreign_frames"] = float(self.foreign_frames)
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
            fb.position_m = _FB_POS.raw(w) * res + self._offset_m if res > 0.0 else math.nan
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
            self.feedback.device_faults = _HB_FAULTS.raw(w)
            self.device_rx_ok = _HB_RX_OK.raw(w)
            self.device_rx_errors = _HB_RX_ERR.raw(w)
            self.device_watchdog_trips = _HB_TRIPS.raw(w)
            self._hb_rx_s = rx_s
        elif cmd_id == CMD_FW_VERSION:
            v = FW_VERSION.decode(payload)
            self.version = (int(v["protocol"]), int(v["fw_major"]), int(v["fw_minor"]),
                            int(v["fw_patch"]))
        elif cmd_id == CMD_PARAM_VALUE:
            v = PARAM_VALUE.decode(payload)
            self.params[int(v["param_id"])] = float(v["value"])
        else:           # a host-to-DSP message: another host on the link
            self._status.frames_rx -= 1
            self.foreign_frames += 1

    @property
    def cmd_seq(self) -> int:
        """Sequence number of the last command sent."""
        return self._cmd_seq

    @property
    def heartbeat_rx_s(self) -> float:
        """time.monotonic() when the newest HEARTBEAT arrived (-inf before any)."""
        return self._hb_rx_s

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
