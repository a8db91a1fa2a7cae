"""The `loop:`, `limits:`, `encoder:` and `driver:` sections."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from rtctl.config.parsed import Parsed
from rtctl.drivers.wire.protocol import COMMAND
from rtctl.drivers.registry import DRIVER_NAMES, DriverOptionError, check_options
from rtctl.core.params import EncoderParams
from rtctl.core.safe_action import (CENTER_RATE_M_S, HOLD_BANDWIDTH_RAD_S, HOLD_LIMIT_SHARE, SAFE_ACTIONS,
                                    SafeAction)
from rtctl.core.schema import Reader
from rtctl.core.units import MA, MM

__all__ = ["LOOP_RATE_HZ_RANGE", "LoopConfig", "LimitsConfig", "DriverConfig", "parse_loop",
           "parse_limits", "parse_encoder", "parse_driver"]

# The loop rate: below 50 Hz no loop can hold a servo valve (ms spool lag); above 20 kHz no
# host-side loop runs in Python. `rtctl hil --rate-hz` takes the same range.
LOOP_RATE_HZ_RANGE = (50.0, 20_000.0)


@dataclass(frozen=True, slots=True)
class LoopConfig:
    rate_hz: float

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    current_limit_a: float
    safe_current_a: float
    safe_action: SafeAction = SafeAction()   # what the device does outside ENABLED


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """Which transport, and its options passed through to the driver (see docs/protocol.md)."""

    name: str = "loopback"
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


def parse_loop(r: Reader, parsed: Parsed) -> LoopConfig:
    lo, hi = LOOP_RATE_HZ_RANGE
    loop = LoopConfig(rate_hz=r.number("rate_hz", ge=lo, le=hi))
    r.done()
    return loop


def parse_limits(r: Reader, parsed: Parsed) -> LimitsConfig:
    """The current limit, the safe current (the valve's bias-compensated null) and the device's
    safe action, its hold law derived from the model's valve gain (rtctl.core.safe_action)."""
    from rtctl.controllers.model import third_order_model
    # The command can carry no more than the protocol's current field (drivers/wire/protocol.py).
    limit = r.number("current_limit_ma", gt=0.0, le=COMMAND.field("current").maximum / MA) * MA
    safe = r.number("safe_current_ma", 0.0) * MA
    if abs(safe) > limit:
        raise r.error("safe_current_ma", f"must lie within +-current_limit_ma ({limit / MA:g})")
    name = r.string("safe_action", "hold", choices=tuple(SAFE_ACTIONS))
    bandwidth = r.number("hold_bandwidth_rad_s", HOLD_BANDWIDTH_RAD_S, gt=0.0, le=100.0)
    share = r.number("hold_limit_share", HOLD_LIMIT_SHARE, gt=0.0, le=1.0)
    rate = r.number("center_rate_mm_s", CENTER_RATE_M_S / MM, gt=0.0, le=1000.0) * MM
    r.done()
    model = parsed["model"]
    action = SafeAction.derive(name, third_order_model(model).velocity_gain_m_s_per_a, model.rated_current_a,
                               bandwidth_rad_s=bandwidth, limit_share=share, center_rate_m_s=rate)
    return LimitsConfig(current_limit_a=limit, safe_current_a=safe, safe_action=action)


def parse_encoder(r: Reader, parsed: Parsed) -> EncoderParams:
    encoder = EncoderParams(
        resolution_m=r.number("resolution_mm", ge=1e-6, le=10.0) * MM,
        noise_std_m=r.number("noise_std_mm", 0.0, ge=0.0, le=10.0) * MM,
        delay_samples=r.integer("delay_samples", 0, ge=0, le=1000),
        seed=r.integer("seed", 0, ge=0, le=2**63 - 1))
    r.done()
    return encoder


def parse_driver(r: Reader, parsed: Parsed) -> DriverConfig:
    """`type` and the backend's options, checked against what the backend declares (opens nothing)."""
    name = r.string("type", "loopback", choices=DRIVER_NAMES)
    options = {k: v for k, v in r.data.items() if k != "type"}
    for k, v in options.items():
        r.raw(k)
        if not isinstance(v, (str, int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
            raise r.error(k, f"must be a string, number or boolean, got {v!r}")
    try:
        check_options(name, options)
    except DriverOptionError as exc:
        raise r.error(exc.key, str(exc)) from None
    r.done()
    return DriverConfig(name, MappingProxyType(options))
