"""Fault injection: `FAULT@SECONDS[:DURATION]` specs and the per-cycle decision what to inject.

The same schedule drives the loopback driver and the virtual DSP, so a fault can be
produced on demand in a test and from the command line (`rtctl hil --inject jump@1.0`).
Time is the device's own: whole periods since the driver was opened (cycle 0 is the
first sample). A fault is active on the cycles whose start lies in
[SECONDS, SECONDS + DURATION), at least one cycle; DURATION defaults per fault
(`DEFAULT_DURATION_S`, inf = until the end of the run).
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

# One bit per fault kind: `FaultSchedule.step` returns the active ones as a mask.
LINK_LOSS = 1 << 0    # read and write fail with EIO (device unplugged)
RX_DROP = 1 << 1      # feedback frames (device -> host) are lost
TX_DROP = 1 << 2      # commands (host -> device) are lost: the device's watchdog trips
CORRUPT = 1 << 3      # bytes of the frames in both directions are corrupted on the wire
STALE = 1 << 4        # the device re-sends its previous feedback frame (same sequence number)
FREEZE = 1 << 5       # the encoder reading is stuck while the frames keep coming
JUMP = 1 << 6         # the encoder reading jumps by JUMP_M (a miscount) and keeps the offset
NAN = 1 << 7          # the position is not a number (loopback) / an invalid reading (DSP)
OVERRUN = 1 << 8      # the host's cycle stalls for DURATION once, at SECONDS
DSP_STALL = 1 << 9    # the device stops: no feedback, commands not applied, its watchdog frozen
CLOCK_FREEZE = 1 << 10   # the frames' device time stands still while the sequence number advances
CLOCK_REWIND = 1 << 11   # the frames' device time steps back one tick per frame
VALVE_STUCK = 1 << 12    # the servo valve's spool sticks where it is: the current no longer moves it
# Host-side faults: the study wraps the controller (rtctl.studies.host_faults); a device ignores them.
SIGN_ERROR = 1 << 13           # the controller's output has the wrong sign
OBSERVER_DIVERGENCE = 1 << 14  # the SMC observer's input gain is corrupted (sign flipped)
HOST_FAULTS = SIGN_ERROR | OBSERVER_DIVERGENCE

FAULTS: dict[str, int] = {
    "link-loss": LINK_LOSS, "rx-drop": RX_DROP, "tx-drop": TX_DROP, "corrupt": CORRUPT,
    "stale": STALE, "freeze": FREEZE, "jump": JUMP, "nan": NAN, "overrun": OVERRUN,
    "dsp-stall": DSP_STALL, "clock-freeze": CLOCK_FREEZE, "clock-rewind": CLOCK_REWIND,
    "valve-stuck": VALVE_STUCK, "sign-error": SIGN_ERROR, "observer-divergence": OBSERVER_DIVERGENCE,
}
FAULT_NAMES: tuple[str, ...] = tuple(FAULTS)
FAULT_DESCRIPTIONS: dict[str, str] = {
    "link-loss": "read and write fail with EIO (device unplugged)",
    "rx-drop": "feedback frames (device -> host) are lost",
    "tx-drop": "commands (host -> device) are lost: the device's watchdog trips",
    "corrupt": "bytes of the frames in both directions are corrupted on the wire",
    "stale": "the device re-sends its previous feedback frame (same sequence number)",
    "freeze": "the encoder reading is stuck while the frames keep coming",
    "jump": "the encoder reading jumps by 5 mm (a miscount) and keeps the offset",
    "nan": "the position is not a number (loopback) / an invalid reading (DSP)",
    "overrun": "the host's cycle stalls for DURATION once, at SECONDS",
    "dsp-stall": "the device stops: no feedback, commands not applied, its watchdog frozen",
    "clock-freeze": "the device time in the frames stands still while the sequence number advances",
    "clock-rewind": "the device time in the frames steps back one tick (10 us) per frame",
    "valve-stuck": "the valve's spool sticks where it is: the current no longer moves it",
    "sign-error": "host side: the controller's output has the wrong sign (rtctl hil only)",
    "observer-divergence": "host side: the SMC observer's input gain flips sign (rtctl hil only)",
}
HOST_FAULT_NAMES: tuple[str, ...] = tuple(n for n, b in FAULTS.items() if b & HOST_FAULTS)

INF = math.inf
DEFAULT_DURATION_S: dict[str, float] = {name: INF for name in FAULT_NAMES}
DEFAULT_DURATION_S["overrun"] = 0.01     # one 10 ms stall: 10 periods at 1 kHz
DEFAULT_DURATION_S["dsp-stall"] = 0.05   # long enough to be seen, short enough to recover from

# Encoder jump: 5 mm = 500 counts of 0.01 mm, some 30 times what the rated flow moves the
# piston in one 1 ms period (0.16 mm), yet inside the 75 mm stroke from any position.
JUMP_M = 0.005


class FaultSpecError(ValueError):
    """A fault spec that cannot be parsed; the message is one line."""


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One scheduled fault."""

    name: str
    start_s: float
    duration_s: float

    @property
    def bit(self) -> int:
        return FAULTS[self.name]

    def __str__(self) -> str:
        if self.duration_s == DEFAULT_DURATION_S[self.name]:
            return f"{self.name}@{self.start_s:g}"
        return f"{self.name}@{self.start_s:g}:{self.duration_s:g}"


def _seconds(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {what} {text!r} is not a number of seconds") from None
    if math.isnan(value):
        raise FaultSpecError(f"fault {spec!r}: {what} must be a number of seconds")
    return value


# No run is longer (rtctl.reference.scenario.MAX_TIME_S): a later start or a longer finite duration is a
# typo, and 1e308 would overflow the cycle arithmetic.
MAX_FAULT_TIME_S = 3600.0


def parse_fault(spec: str) -> FaultSpec:
    """`FAULT@SECONDS[:DURATION]`, e.g. `rx-drop@1.0:0.001`; FaultSpecError with one line."""
    text = spec.strip()
    name, at, when = text.partition("@")
    name = name.strip().lower()
    if not at:
        raise FaultSpecError(f"fault {spec!r}: expected FAULT@SECONDS[:DURATION], "
                             f"FAULT one of {', '.join(FAULT_NAMES)}")
    if name not in FAULTS:
        raise FaultSpecError(f"fault {spec!r}: unknown fault {name!r}; choose one of "
                             f"{', '.join(FAULT_NAMES)}")
    start_text, colon, dur_text = when.partition(":")
    start = _seconds(start_text, "start", spec)
    if not (math.isfinite(start) and start >= 0.0):
        raise FaultSpecError(f"fault {spec!r}: start must be a finite number of seconds >= 0")
    if start > MAX_FAULT_TIME_S:
        raise FaultSpecError(f"fault {spec!r}: start must be at most {MAX_FAULT_TIME_S:g} seconds")
    duration = _seconds(dur_text, "duration", spec) if colon else DEFAULT_DURATION_S[name]
    if not duration > 0.0:
        raise FaultSpecError(f"fault {spec!r}: duration must be > 0 seconds")
    if math.isfinite(duration) and duration > MAX_FAULT_TIME_S:
        raise FaultSpecError(f"fault {spec!r}: duration must be at most {MAX_FAULT_TIME_S:g} seconds (or inf)")
    if name == "overrun" and not math.isfinite(duration):
        raise FaultSpecError(f"fault {spec!r}: an overrun needs a finite duration")
    return FaultSpec(name, start, duration)


def parse_faults(specs: Iterable[str]) -> tuple[FaultSpec, ...]:
    """Several specs, in the order given."""
    return tuple(parse_fault(s) for s in specs)


class FaultEvent:
    """A spec turned into whole device cycles, and when the device first applied it."""

    __slots__ = ("spec", "bit", "start_cycle", "end_cycle", "applied_cycle")

    def __init__(self, spec: FaultSpec, period_s: float) -> None:
        self.spec = spec
        self.bit = spec.bit
        # 1e-9 absorbs the binary noise of SECONDS / period (1.0 / 0.001 = 999.9999999999999).
        self.start_cycle = math.ceil(spec.start_s / period_s - 1e-9)
        if math.isfinite(spec.duration_s):
            n = max(1, math.ceil(spec.duration_s / period_s - 1e-9))
            self.end_cycle = self.start_cycle + n
        else:
            self.end_cycle = 1 << 62
        self.applied_cycle = -1

    @property
    def n_cycles(self) -> int:
        return self.end_cycle - self.start_cycle


class FaultSchedule:
    """Which faults are active at each device cycle; `step()` is cheap and allocates nothing."""

    def __init__(self, specs: Sequence[FaultSpec], period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError("period_s must be > 0")
        self.period_s = period_s
        self.events: tuple[FaultEvent, ...] = tuple(FaultEvent(s, period_s) for s in specs)
        self.mask = 0       # active at the last step()
        self.rising = 0     # became active at the last step()
        self.cycle = -1
        self.onset = -1     # the first cycle any fault was active

    def __bool__(self) -> bool:
        return bool(self.events)

    def reset(self) -> None:
        self.mask = 0
        self.rising = 0
        self.cycle = -1
        self.onset = -1
        for e in self.events:
            e.applied_cycle = -1

    def step(self, cycle: int) -> int:
        """The mask of faults active at device cycle `cycle` (also kept in `mask`, edges in `rising`)."""
        mask = 0
        for e in self.events:
            if e.start_cycle <= cycle < e.end_cycle:
                mask |= e.bit
                if e.applied_cycle < 0:
                    e.applied_cycle = cycle
        if mask and self.onset < 0:
            self.onset = cycle
        self.rising = mask & ~self.mask
        self.mask = mask
        self.cycle = cycle
        return mask

    def duration_s(self, bit: int) -> float:
        """Duration of the active event of kind `bit` (for one-shot faults such as an overrun)."""
        for e in self.events:
            if e.bit == bit and e.start_cycle <= self.cycle < e.end_cycle:
                return e.spec.duration_s
        return 0.0


def flip_bits(data: bytes | bytearray, rng: random.Random, n_bits: int | None = None) -> bytes:
    """`data` with 1-3 of its first `n_bits` bits (default: all) flipped: what line noise does
    to a frame (a CRC-16 detects every such error in a frame of the protocol's size)."""
    spoilt = bytearray(data)
    n = 8 * len(spoilt) if n_bits is None else n_bits
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(n)
        spoilt[i >> 3] ^= 1 << (i & 7)
    return bytes(spoilt)
