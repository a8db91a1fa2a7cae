"""The wire protocol between the host and the DSP board: one source of truth.

Every message is a list of bit fields in a little-endian ("Intel", DBC `@1`)
payload of at most 8 bytes, so the same payload rides in a classic CAN frame
(`can_codec`) and in a COBS/CRC serial frame (`serial_codec`). Scaling, ranges
and units live here only; `configs/rtctl.dbc` is generated from these tables
(`rtctl dbc --out configs/rtctl.dbc --overwrite`) and a test checks
that the shipped file matches. docs/protocol.md describes the same in prose.
The host's side of the protocol (handshake, feedback bookkeeping, command
sequencing) is `rtctl.drivers.backends.host_protocol`.

Physical value = raw * scale + offset.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from rtctl.drivers.base import ProtocolError

PROTOCOL_VERSION = 2   # 2: HEARTBEAT.lock, the safe action's parameters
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

# HEARTBEAT.state values.
STATE_IDLE = 0          # the safe action (docs/protocol.md), waiting for enable
STATE_ENABLED = 1       # valve follows COMMAND.current
STATE_SAFE_FAULT = 2    # watchdog tripped: the safe action until an enable edge
STATE_NAMES = {STATE_IDLE: "IDLE", STATE_ENABLED: "ENABLED", STATE_SAFE_FAULT: "SAFE_FAULT"}

# Device fault bits: FEEDBACK.faults and HEARTBEAT.faults on the wire, Feedback.device_faults
# on the host (the virtual DSP and the loopback driver report the same).
FAULT_WATCHDOG = 1 << 0      # no valid new command within the device's watchdog time (latched)
FAULT_END_STOP = 1 << 1      # piston at a mechanical end stop
FAULT_SENSOR = 1 << 2        # encoder fault reported by the device
FAULT_OVERCURRENT = 1 << 3   # commanded current above the valve rating (clamped to it)
# Their one spelling: the config's safety.device_fault_bits, fault causes, the daemon's status.
DEVICE_FAULT_BITS: Mapping[str, int] = MappingProxyType({
    "watchdog": FAULT_WATCHDOG, "end_stop": FAULT_END_STOP, "sensor": FAULT_SENSOR,
    "overcurrent": FAULT_OVERCURRENT})


def device_fault_names(bits: int) -> list[str]:
    """The names of the device fault bits set in `bits`, in bit order."""
    return [name for name, bit in DEVICE_FAULT_BITS.items() if bits & bit]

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
PARAM_SAFE_ACTION = 10              # 0 zero-current, 1 hold, 2 center (rtctl.core.safe_action)
PARAM_HOLD_GAIN_A_PER_M = 11        # k_p of the hold law
PARAM_HOLD_INTEGRAL_A_PER_M_S = 12  # k_i of the hold law
PARAM_HOLD_LIMIT_A = 13             # |i - safe current| <= this in hold and center
PARAM_CENTER_RATE_M_S = 14          # center: the target's slew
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
    PARAM_SAFE_ACTION: "safe_action",
    PARAM_HOLD_GAIN_A_PER_M: "hold_gain_a_per_m",
    PARAM_HOLD_INTEGRAL_A_PER_M_S: "hold_integral_a_per_m_s",
    PARAM_HOLD_LIMIT_A: "hold_limit_a",
    PARAM_CENTER_RATE_M_S: "center_rate_m_s",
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


def _unsigned(name: str, start: int, length: int, **kw: object) -> Field:
    return Field(name, start, length, **kw)  # type: ignore[arg-type]


COMMAND = Message(
    "COMMAND", CMD_COMMAND, "HOST", 6, (
        _unsigned("seq", 0, 8, comment="increments by 1 per command; a repeat does not feed the watchdog"),
        _unsigned("enable", 8, 1, comment="1: follow current; 0: safe current, and clears a latched fault"),
        _unsigned("current", 16, 32, signed=True, scale=1e-9, unit="A", comment="valve current"),
    ), comment="Valve-current set-point, sent by the host every control period.")

FEEDBACK = Message(
    "FEEDBACK", CMD_FEEDBACK, "DSP", 8, (
        _unsigned("position", 0, 24, signed=True, unit="counts", comment="encoder position"),
        _unsigned("seq", 24, 8, comment="increments by 1 per feedback frame"),
        _unsigned("cmd_seq", 32, 8, comment="seq of the last COMMAND applied"),
        _unsigned("faults", 40, 8, comment="fault bits, as in the heartbeat"),
        _unsigned("time", 48, 16, scale=1e-5, unit="s", comment="DSP time of the encoder sample, wraps at 0.65536 s"),
    ), comment="Encoder sample, sent at the feedback rate.", cycle_time_ms=1)

HEARTBEAT = Message(
    "HEARTBEAT", CMD_HEARTBEAT, "DSP", 8, (
        _unsigned("state", 0, 4, choices=STATE_NAMES),
        _unsigned("lock", 4, 1, comment="hydraulic lock output: 1 in every state the valve is not following the host"),
        _unsigned("faults", 8, 8, comment="bit0 watchdog (latched), bit1 end stop, bit2 sensor, bit3 overcurrent"),
        _unsigned("rx_ok", 16, 16, comment="valid frames received, wraps"),
        _unsigned("rx_errors", 32, 16, comment="frames rejected (CRC or malformed), wraps"),
        _unsigned("watchdog_trips", 48, 16, comment="watchdog trips since power-up, wraps"),
    ), comment="DSP state and counters, sent at the heartbeat rate.", cycle_time_ms=100)

VERSION_REQUEST = Message(
    "VERSION_REQUEST", CMD_VERSION_REQUEST, "HOST", 0, (), comment="Request a FW_VERSION frame.")

FW_VERSION = Message(
    "FW_VERSION", CMD_FW_VERSION, "DSP", 8, (
        _unsigned("protocol", 0, 8, comment="PROTOCOL_VERSION the DSP speaks"),
        _unsigned("fw_major", 8, 8),
        _unsigned("fw_minor", 16, 8),
        _unsigned("fw_patch", 24, 8),
        _unsigned("uptime", 32, 32, scale=1e-3, unit="s", comment="time since DSP start"),
    ), comment="Answer to VERSION_REQUEST.")

PARAM_READ = Message(
    "PARAM_READ", CMD_PARAM_READ, "HOST", 2, (
        _unsigned("param_id", 0, 16, choices=PARAM_NAMES),
    ), comment="Request a PARAM_VALUE frame.")

PARAM_VALUE = Message(
    "PARAM_VALUE", CMD_PARAM_VALUE, "DSP", 6, (
        _unsigned("param_id", 0, 16, comment="as requested; unknown ids answer NaN"),
        _unsigned("value", 16, 32, is_float=True, comment="SI units; NaN for an unknown parameter"),
    ), comment="Answer to PARAM_READ.")

MESSAGES: tuple[Message, ...] = (COMMAND, FEEDBACK, HEARTBEAT, VERSION_REQUEST, FW_VERSION,
                                 PARAM_READ, PARAM_VALUE)
BY_ID: dict[int, Message] = {m.cmd_id: m for m in MESSAGES}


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
