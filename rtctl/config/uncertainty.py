"""The `uncertainty:` section: how far a rig may differ from the documented plant.

Each entry names a physical parameter (a `plant:` or `encoder:` key, in that key's unit)
with a range and a one-line basis:

    uncertainty:
      rated_flow_l_min: {factor: [0.6, 1.4], basis: "valve rating and supply pressure assumed"}
      valve_null_bias_ma: {range: [-0.4, 0.4], basis: "+-2 % of rated, data-sheet limit"}

`factor` multiplies the nominal value; `range` gives absolute values in the key's unit.
Drawing variants from the set and applying one is rtctl/studies/uncertainty.py's job.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from rtctl.config.parsed import Parsed
from rtctl.core.schema import Reader

__all__ = ["UncertainParameter", "UNCERTAIN_PARAMETERS", "Range", "UncertaintySet", "parse_uncertainty"]


@dataclass(frozen=True, slots=True)
class UncertainParameter:
    """What a range of one parameter may be: its kinds, whole values or not, physical bounds."""

    kinds: tuple[str, ...] = ("factor", "range")
    integer: bool = False
    lower: float = 0.0          # physical lower bound of the value (absolute, key's unit)
    upper: float = math.inf


# The parameters a set may name, in the order a variant applies them (the flow gain before
# the supply pressure that scales the flow): rtctl.studies.uncertainty.PARAMETERS applies each one.
UNCERTAIN_PARAMETERS: Mapping[str, UncertainParameter] = MappingProxyType({
    "rated_flow_l_min": UncertainParameter(lower=1e-9),
    "valve_null_bias_ma": UncertainParameter(lower=-1000.0),
    "spool_time_constant_ms": UncertainParameter(lower=1e-6),
    "bulk_modulus_pa": UncertainParameter(lower=1e6),
    "mass_kg": UncertainParameter(lower=1e-3),
    "damping_n_s_per_m": UncertainParameter(),
    "spring_n_per_m": UncertainParameter(),
    "leakage_m5_per_n_s": UncertainParameter(),
    "supply_pressure_bar": UncertainParameter(lower=1e-3),
    "coulomb_friction_n": UncertainParameter(),
    "noise_std_mm": UncertainParameter(),
    "delay_samples": UncertainParameter(kinds=("range",), integer=True, upper=1000.0),
    "disturbance_scale": UncertainParameter(kinds=("factor",)),
})


@dataclass(frozen=True, slots=True)
class Range:
    """The range of one parameter: a factor on the nominal value, or absolute values."""

    name: str
    kind: str            # "factor" or "range"
    low: float
    high: float
    basis: str

    def value(self, nominal: float, u: float) -> float:
        """The parameter's value (key's unit) at the fraction u in [0, 1) of the range."""
        if UNCERTAIN_PARAMETERS[self.name].integer:
            # whole values low..high, each with the same share of [0, 1)
            return float(min(self.high, math.floor(self.low + u * (self.high - self.low + 1.0))))
        x = self.low + u * (self.high - self.low)
        return x * nominal if self.kind == "factor" else x


@dataclass(frozen=True, slots=True)
class UncertaintySet:
    ranges: tuple[Range, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.ranges)


def _pair(r: Reader, key: str) -> tuple[float, float]:
    values = r.numbers(key)
    if len(values) != 2 or not values[0] <= values[1]:
        raise r.error(key, f"must be [low, high] with low <= high, got {values}")
    if max(abs(values[0]), abs(values[1])) > 1e6:
        raise r.error(key, "is not a plausible range")
    return values[0], values[1]


def _range(name: str, sec: Reader) -> Range:
    param = UNCERTAIN_PARAMETERS[name]
    kinds = [k for k in ("factor", "range") if sec.has(k)]
    if len(kinds) != 1 or kinds[0] not in param.kinds:
        raise sec.error(None, f"give exactly one of {' or '.join(param.kinds)}: [low, high]")
    kind = kinds[0]
    low, high = _pair(sec, kind)
    if kind == "factor" and low < 0.0:
        raise sec.error(kind, f"factors must be >= 0, got {low:g}")
    if kind == "range" and (low < param.lower or high > param.upper):
        raise sec.error(kind, f"must lie within [{param.lower:g}, {param.upper:g}]")
    if param.integer and (low != int(low) or high != int(high)):
        raise sec.error(kind, "must be whole numbers")
    basis = sec.string("basis")
    if not basis.strip():
        raise sec.error("basis", "must say in one line why the range is what it is")
    sec.done()
    return Range(name, kind, low, high, basis)


def parse_uncertainty(r: Reader, parsed: Parsed | None = None) -> UncertaintySet:
    """The `uncertainty:` section (empty when absent)."""
    ranges = []
    for name in list(r.data):
        if name not in UNCERTAIN_PARAMETERS:
            raise r.error(name, f"unknown parameter; choose from {', '.join(UNCERTAIN_PARAMETERS)}")
        ranges.append(_range(name, r.section(name, required=True)))
    r.done()
    return UncertaintySet(tuple(ranges))
