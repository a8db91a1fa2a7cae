"""The uncertainty set: how far a rig may differ from the documented plant, and samples of it.

A config's `uncertainty:` section names physical parameters, each with a range and a
one-line basis:

    uncertainty:
      rated_flow_l_min: {factor: [0.6, 1.4], basis: "valve rating and supply pressure assumed"}
      valve_null_bias_ma: {range: [-0.4, 0.4], basis: "+-2 % of rated, data-sheet limit"}

`factor` multiplies the nominal value; `range` gives absolute values in the key's unit.
`latin_hypercube` draws variants (a Latin hypercube over the ranges, seeded);
`apply_variant` makes the simulated plant, encoder and disturbance of one variant while
the controllers' model stays the config's nominal one: only the world changes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from rtctl.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.schema import Reader
from rtctl.units import BAR, L_MIN, MA, MM, MS

if TYPE_CHECKING:
    from rtctl.config import Config
    from rtctl.scenario import Scenario

__all__ = ["PARAMETERS", "Range", "UncertaintySet", "Variant", "parse_uncertainty",
           "latin_hypercube", "nominal_variant", "apply_variant"]


@dataclass(frozen=True, slots=True)
class World:
    """What a variant changes: the simulated plant, the encoder and the disturbance."""

    plant: HydraulicParams
    encoder: EncoderParams
    disturbance: DisturbanceParams


def _plant_field(field: str, scale: float) -> tuple[Callable[[World], float], Callable[[World, float], World]]:
    def get(w: World) -> float:
        return getattr(w.plant, field) / scale

    def put(w: World, value: float) -> World:
        return dataclasses.replace(w, plant=dataclasses.replace(w.plant, **{field: value * scale}))
    return get, put


def _flow_get(w: World) -> float:
    return w.plant.rated_flow_m3_s


def _flow_put(w: World, value: float) -> World:
    # The flow gain scales the orifice area gradient: the flow at the nominal supply
    # pressure and the same spool stroke changes by value / nominal.
    ratio = value / w.plant.rated_flow_m3_s
    return dataclasses.replace(w, plant=dataclasses.replace(
        w.plant, area_gradient_m=w.plant.area_gradient_m * ratio))


def _friction_get(w: World) -> float:
    return w.plant.coulomb_friction_n


def _friction_put(w: World, value: float) -> World:
    # Breakaway friction keeps its ratio to the sliding friction.
    p = w.plant
    ratio = p.static_friction_n / p.coulomb_friction_n if p.coulomb_friction_n > 0.0 else 1.0
    return dataclasses.replace(w, plant=dataclasses.replace(
        p, coulomb_friction_n=value, static_friction_n=value * ratio))


def _noise_put(w: World, value: float) -> World:
    return dataclasses.replace(w, encoder=dataclasses.replace(w.encoder, noise_std_m=value * MM))


def _delay_put(w: World, value: float) -> World:
    return dataclasses.replace(w, encoder=dataclasses.replace(w.encoder, delay_samples=int(value)))


def _disturbance_put(w: World, value: float) -> World:
    d = w.disturbance
    return dataclasses.replace(w, disturbance=dataclasses.replace(
        d, constant_n=d.constant_n * value, sine_amplitude_n=d.sine_amplitude_n * value,
        turbulence_rms_n=d.turbulence_rms_n * value, step_n=d.step_n * value))


@dataclass(frozen=True, slots=True)
class Parameter:
    """One uncertain quantity: its nominal value in the key's unit, and how a value is applied."""

    get: Callable[[World], float]
    put: Callable[[World, float], World]
    kinds: tuple[str, ...] = ("factor", "range")
    integer: bool = False
    lower: float = 0.0          # physical lower bound of the value (absolute, key's unit)
    upper: float = math.inf


# Parameter names are the config keys (plant:, encoder:) they act on, in the same units.
PARAMETERS: Mapping[str, Parameter] = MappingProxyType({
    "rated_flow_l_min": Parameter(lambda w: _flow_get(w) / L_MIN,
                                  lambda w, v: _flow_put(w, v * L_MIN), lower=1e-9),
    "valve_null_bias_ma": Parameter(*_plant_field("valve_null_bias_a", MA), lower=-1000.0),
    "spool_time_constant_ms": Parameter(*_plant_field("spool_time_constant_s", MS), lower=1e-6),
    "bulk_modulus_pa": Parameter(*_plant_field("bulk_modulus_pa", 1.0), lower=1e6),
    "mass_kg": Parameter(*_plant_field("mass_kg", 1.0), lower=1e-3),
    "damping_n_s_per_m": Parameter(*_plant_field("damping_n_s_per_m", 1.0)),
    "spring_n_per_m": Parameter(*_plant_field("spring_n_per_m", 1.0)),
    "leakage_m5_per_n_s": Parameter(*_plant_field("leakage_m5_per_n_s", 1.0)),
    "supply_pressure_bar": Parameter(*_plant_field("supply_pressure_pa", BAR), lower=1e-3),
    "coulomb_friction_n": Parameter(_friction_get, _friction_put),
    "noise_std_mm": Parameter(lambda w: w.encoder.noise_std_m / MM, _noise_put),
    "delay_samples": Parameter(lambda w: float(w.encoder.delay_samples), _delay_put,
                               kinds=("range",), integer=True, upper=1000.0),
    "disturbance_scale": Parameter(lambda w: 1.0, _disturbance_put, kinds=("factor",)),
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
        if PARAMETERS[self.name].integer:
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


@dataclass(frozen=True, slots=True)
class Variant:
    """One drawn rig: index in the campaign, each parameter's value (key's unit) and, where
    the nominal value is not 0, its factor on the nominal value."""

    index: int
    values: Mapping[str, float]
    factors: Mapping[str, float]


def parse_uncertainty(r: Reader) -> UncertaintySet:
    """The `uncertainty:` section (empty when absent)."""
    ranges = []
    for name in list(r.data):
        if name not in PARAMETERS:
            raise r.error(name, f"unknown parameter; choose from {', '.join(PARAMETERS)}")
        sec = r.section(name, required=True)
        param = PARAMETERS[name]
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
        ranges.append(Range(name, kind, low, high, basis))
    r.done()
    return UncertaintySet(tuple(ranges))


def _pair(r: Reader, key: str) -> tuple[float, float]:
    values = r.numbers(key)
    if len(values) != 2 or not values[0] <= values[1]:
        raise r.error(key, f"must be [low, high] with low <= high, got {values}")
    if max(abs(values[0]), abs(values[1])) > 1e6:
        raise r.error(key, "is not a plausible range")
    return values[0], values[1]


def _world(config: Config, scenario: Scenario) -> World:
    return World(config.plant, config.encoder, scenario.disturbance)


def _variant(index: int, uset: UncertaintySet, world: World, u: Sequence[float]) -> Variant:
    values: dict[str, float] = {}
    factors: dict[str, float] = {}
    for rng, ui in zip(uset.ranges, u):
        nominal = PARAMETERS[rng.name].get(world)
        value = rng.value(nominal, float(ui))
        values[rng.name] = value
        if rng.kind == "factor":
            factors[rng.name] = rng.low + float(ui) * (rng.high - rng.low)
        elif nominal != 0.0:
            factors[rng.name] = value / nominal
    return Variant(index, MappingProxyType(values), MappingProxyType(factors))


def latin_hypercube(config: Config, scenario: Scenario, n: int, seed: int) -> list[Variant]:
    """n variants of the config's uncertainty set: a Latin hypercube (scipy.stats.qmc), so that
    each parameter's range is covered in n equal strata; the same seed gives the same variants."""
    if n < 1:
        raise ValueError("n must be >= 1")
    uset = config.uncertainty
    world = _world(config, scenario)
    if not uset.ranges:
        return [_variant(i, uset, world, ()) for i in range(n)]
    from scipy.stats import qmc  # a study tool's dependency, imported only here

    u = qmc.LatinHypercube(d=len(uset.ranges), seed=seed).random(n)
    return [_variant(i, uset, world, row) for i, row in enumerate(u)]


def nominal_variant(config: Config) -> Variant:
    """The documented plant itself (index -1): every factor 1."""
    return Variant(-1, MappingProxyType({}), MappingProxyType({}))


def apply_variant(config: Config, scenario: Scenario, variant: Variant) -> tuple[Config, Scenario]:
    """The config and scenario of one variant: plant, encoder and disturbance changed, the
    controllers' model and everything else as configured. The encoder's noise seed moves
    with the variant's index so that variants do not share one noise sequence."""
    world = _world(config, scenario)
    # In PARAMETERS' order: the flow gain is set before the supply pressure scales the flow.
    for name in PARAMETERS:
        if name in variant.values:
            world = PARAMETERS[name].put(world, variant.values[name])
    encoder = world.encoder
    if variant.index >= 0:
        encoder = dataclasses.replace(encoder, seed=encoder.seed + 1 + variant.index)
    return (dataclasses.replace(config, plant=world.plant, encoder=encoder),
            dataclasses.replace(scenario, disturbance=world.disturbance))


def describe(uset: UncertaintySet) -> list[dict[str, Any]]:
    """The set as JSON-able rows (for reports)."""
    return [{"parameter": r.name, "kind": r.kind, "low": r.low, "high": r.high, "basis": r.basis}
            for r in uset.ranges]
