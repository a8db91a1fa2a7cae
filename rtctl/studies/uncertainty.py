"""Samples of the uncertainty set, and the world of one sample.

The set itself (the config's `uncertainty:` section, which parameters it may name and in
what units) is rtctl/config/uncertainty.py. `latin_hypercube` draws variants (a Latin
hypercube over the ranges, seeded); `apply_variant` makes the simulated plant, encoder and
disturbance of one variant while the controllers' model stays the config's nominal one:
only the world changes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from rtctl.config.uncertainty import UNCERTAIN_PARAMETERS, UncertaintySet
from rtctl.core.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.core.units import BAR, L_MIN, MA, MM, MS

if TYPE_CHECKING:
    from rtctl.config import Config
    from rtctl.reference.scenario import Scenario

__all__ = ["PARAMETERS", "World", "Variant", "latin_hypercube", "corner_variants", "nominal_variant", "apply_variant",
           "describe"]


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
    """How one uncertain quantity is read from a world (its nominal value, key's unit) and put."""

    get: Callable[[World], float]
    put: Callable[[World, float], World]


# Keyed and ordered as rtctl.config.uncertainty.UNCERTAIN_PARAMETERS (the names the set may
# give): the config keys (plant:, encoder:) they act on, in the same units.
PARAMETERS: Mapping[str, Parameter] = MappingProxyType({
    "rated_flow_l_min": Parameter(lambda w: _flow_get(w) / L_MIN, lambda w, v: _flow_put(w, v * L_MIN)),
    "valve_null_bias_ma": Parameter(*_plant_field("valve_null_bias_a", MA)),
    "spool_time_constant_ms": Parameter(*_plant_field("spool_time_constant_s", MS)),
    "bulk_modulus_pa": Parameter(*_plant_field("bulk_modulus_pa", 1.0)),
    "mass_kg": Parameter(*_plant_field("mass_kg", 1.0)),
    "damping_n_s_per_m": Parameter(*_plant_field("damping_n_s_per_m", 1.0)),
    "spring_n_per_m": Parameter(*_plant_field("spring_n_per_m", 1.0)),
    "leakage_m5_per_n_s": Parameter(*_plant_field("leakage_m5_per_n_s", 1.0)),
    "supply_pressure_bar": Parameter(*_plant_field("supply_pressure_pa", BAR)),
    "coulomb_friction_n": Parameter(_friction_get, _friction_put),
    "noise_std_mm": Parameter(lambda w: w.encoder.noise_std_m / MM, _noise_put),
    "delay_samples": Parameter(lambda w: float(w.encoder.delay_samples), _delay_put),
    "disturbance_scale": Parameter(lambda w: 1.0, _disturbance_put),
})
if tuple(PARAMETERS) != tuple(UNCERTAIN_PARAMETERS):   # one list of names, in one order
    raise ImportError("rtctl.studies.uncertainty.PARAMETERS and the config's UNCERTAIN_PARAMETERS differ")


@dataclass(frozen=True, slots=True)
class Variant:
    """One drawn rig: index in the campaign, each parameter's value (key's unit) and, where
    the nominal value is not 0, its factor on the nominal value."""

    index: int
    values: Mapping[str, float]
    factors: Mapping[str, float]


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


# The weak rig of the set: each parameter at the edge that costs the servo authority or
# margin (less flow and supply, a slower spool, softer oil, more mass, friction, leakage,
# damping and spring, the most delay and noise, the negative bias).
WEAK_EDGES: Mapping[str, float] = MappingProxyType({
    "rated_flow_l_min": 0.0, "valve_null_bias_ma": 0.0, "spool_time_constant_ms": 1.0,
    "bulk_modulus_pa": 0.0, "mass_kg": 1.0, "damping_n_s_per_m": 1.0, "spring_n_per_m": 1.0,
    "leakage_m5_per_n_s": 1.0, "supply_pressure_bar": 0.0, "coulomb_friction_n": 1.0,
    "noise_std_mm": 1.0, "delay_samples": 1.0, "disturbance_scale": 1.0})


def corner_variants(config: Config, scenario: Scenario, first_index: int) -> list[Variant]:
    """The set's corners: every parameter at its low edge, every one at its high edge, and the
    weak rig (`WEAK_EDGES`), indices first_index.. (their noise seeds differ from the samples')."""
    uset = config.uncertainty
    world = _world(config, scenario)
    rows = ([0.0] * len(uset.ranges), [1.0] * len(uset.ranges),
            [WEAK_EDGES.get(r.name, 0.5) for r in uset.ranges])
    return [_variant(first_index + k, uset, world, u) for k, u in enumerate(rows)]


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
