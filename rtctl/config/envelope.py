"""The `envelope:` section: what the rig, the host and the helmsman may do that is no fault.

Beside the `uncertainty:` set (how far the rig's parameters may differ from the documented
ones) the envelope bounds what happens *to* the rig in service: the load on the piston, its
sudden changes, a valve out of adjustment beyond the set's null bias, stalls of a host
without real-time guarantees, the loop rates the bounds are checked over, and the
references the helmsman commands. The safety checks derive their thresholds from the
model, the set and the envelope (rtctl/runtime/bounds.py, docs/safety.md); nothing inside
the envelope may trip them.

    envelope:
      load_share: 0.7             # sustained load, share of the stall force Ap Ps
      load_step_share: 0.85       # a sudden change of the load (step, or either edge of an impulse)
      load_impulse_ms: 5.0
      null_bias_error_ma: 3.0     # how far the rig's valve null may lie from the model's
      host_stall_ms: 2.0          # a stall the loop rides through whatever the current
      loop_rate_hz: [250, 2000]
      command_speed_mm_s: 158.0   # the helmsman's references move no faster than this
      command_frequency_hz: 2.0   # sines and chirps up to this

Every key has a default (the values above); a config without the section gets them all.
"""

from __future__ import annotations

from dataclasses import dataclass

from rtctl.config.basic import LOOP_RATE_HZ_RANGE
from rtctl.config.parsed import Parsed
from rtctl.config.uncertainty import UncertaintySet
from rtctl.core.schema import ConfigError, Reader
from rtctl.core.units import MA, MM, MS

__all__ = ["OperatingEnvelope", "parse_envelope", "check_envelope", "set_null_bias_error_a"]


@dataclass(frozen=True, slots=True)
class OperatingEnvelope:
    """The `envelope:` section in SI (shares are of the model's stall force Ap Ps)."""

    load_share: float = 0.7
    load_step_share: float = 0.85
    load_impulse_s: float = 5e-3
    null_bias_error_a: float = 3e-3
    host_stall_s: float = 2e-3
    loop_rate_hz: tuple[float, float] = (250.0, 2000.0)
    command_speed_m_s: float = 0.158
    command_frequency_hz: float = 2.0


DEFAULT = OperatingEnvelope()


def set_null_bias_error_a(uncertainty: UncertaintySet, model_bias_a: float) -> float:
    """How far the set lets the rig's null bias lie from the model's (A); 0 when the set has no range."""
    for r in uncertainty.ranges:
        if r.name == "valve_null_bias_ma":
            if r.kind == "factor":
                return max(abs(model_bias_a * (r.low - 1.0)), abs(model_bias_a * (r.high - 1.0)))
            return max(abs(r.low * MA - model_bias_a), abs(r.high * MA - model_bias_a))
    return 0.0


def _rates(r: Reader) -> tuple[float, float]:
    if not r.has("loop_rate_hz"):
        return DEFAULT.loop_rate_hz
    values = r.numbers("loop_rate_hz")
    lo, hi = LOOP_RATE_HZ_RANGE
    if len(values) != 2 or not lo <= values[0] <= values[1] <= hi:
        raise r.error("loop_rate_hz", f"must be [low, high] within [{lo:g}, {hi:g}] Hz, got {values}")
    return values[0], values[1]


def parse_envelope(r: Reader, parsed: Parsed) -> OperatingEnvelope:
    """Absent: the defaults. The null bias error must cover the set's, and the valve's rating bounds it."""
    model = parsed["model"]
    load = r.number("load_share", DEFAULT.load_share, gt=0.0, lt=1.0)
    step = r.number("load_step_share", DEFAULT.load_step_share, ge=0.0, le=2.0)
    impulse = r.number("load_impulse_ms", DEFAULT.load_impulse_s / MS, gt=0.0, le=10_000.0) * MS
    set_bias = set_null_bias_error_a(parsed["uncertainty"], model.valve_null_bias_a)
    bias = r.number("null_bias_error_ma", DEFAULT.null_bias_error_a / MA, ge=0.0) * MA
    if bias < set_bias - 1e-12:
        raise r.error("null_bias_error_ma", f"must cover the uncertainty set's {set_bias / MA:g} mA "
                                            f"(uncertainty.valve_null_bias_ma against the model's "
                                            f"{parsed.model_key('valve_null_bias_ma')} = "
                                            f"{model.valve_null_bias_a / MA:g} mA), got {bias / MA:g}")
    if bias >= model.rated_current_a:
        raise r.error("null_bias_error_ma", f"must be < the valve's rating {model.rated_current_a / MA:g} mA "
                                            f"({parsed.model_key('rated_current_ma')}), got {bias / MA:g}")
    stall = r.number("host_stall_ms", DEFAULT.host_stall_s / MS, ge=0.0, le=60_000.0) * MS
    rates = _rates(r)
    speed = r.number("command_speed_mm_s", DEFAULT.command_speed_m_s / MM, gt=0.0, le=100_000.0) * MM
    freq = r.number("command_frequency_hz", DEFAULT.command_frequency_hz, gt=0.0, le=1000.0)
    r.done()
    return OperatingEnvelope(load_share=load, load_step_share=step, load_impulse_s=impulse,
                             null_bias_error_a=bias, host_stall_s=stall, loop_rate_hz=rates,
                             command_speed_m_s=speed, command_frequency_hz=freq)


def check_envelope(rate_hz: float, envelope: OperatingEnvelope, source: str) -> None:
    """`rtctl check-config`: the loop runs at a rate the envelope's bounds were checked over."""
    lo, hi = envelope.loop_rate_hz
    if not lo <= rate_hz <= hi:
        raise ConfigError(f"{source}: loop.rate_hz: {rate_hz:g} Hz lies outside the envelope's "
                          f"{lo:g}-{hi:g} Hz (envelope.loop_rate_hz)")
