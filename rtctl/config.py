"""The rtctl config file: YAML with engineering units in the key names -> frozen SI objects.

Conversion to SI happens here, once. Any problem raises `ConfigError` with one line
naming the file, the key and what is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from rtctl.drivers.protocol import COMMAND
from rtctl.params import EncoderParams, HydraulicParams, check_substeps
from rtctl.schema import ConfigError, Reader, load_yaml
from rtctl.uncertainty import UncertaintySet, parse_uncertainty
from rtctl.units import BAR, L_MIN, MA, MM, MS

__all__ = ["Config", "ConfigError", "LoopConfig", "LimitsConfig", "DriverConfig", "load_config",
           "default_config_path", "configs_dir"]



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


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """Which transport, and its options passed through to the driver (see docs/protocol.md)."""

    name: str = "loopback"
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True, slots=True)
class Config:
    source: str
    loop: LoopConfig
    limits: LimitsConfig
    plant: HydraulicParams         # the simulated truth
    model: HydraulicParams         # the controllers' nominal model
    encoder: EncoderParams
    controllers: Mapping[str, Any]  # controller name -> its frozen gains object
    driver: DriverConfig
    uncertainty: UncertaintySet = UncertaintySet()   # how far the real rig may differ from `plant`
    raw: Mapping[str, Any] = field(repr=False, default_factory=dict)  # the parsed YAML, for sections read elsewhere


# key -> (SI scale, bounds as Reader.number kwargs). The bounds are what an electro-hydraulic
# servo of any size this controller could drive can physically have (a 1 mm^2 to 0.1 m^2
# piston, 1-1000 bar, mineral oil to water-glycol, a gram to ten tonnes moving): they catch
# a mistyped exponent, not an unusual design ("gt": 0 first, so a sign error reads as one).
# How stiff the whole set is, is checked against the loop period by the plant's sub-step
# bound (rtctl.params.check_substeps).
_HYDRAULIC_KEYS: dict[str, tuple[float, dict[str, float]]] = {
    "piston_area_m2": (1.0, {"gt": 0.0, "ge": 1e-6, "le": 0.1}),
    "rated_flow_l_min": (L_MIN, {"gt": 0.0, "ge": 1e-3, "le": 1e4}),
    "discharge_coeff": (1.0, {"gt": 0.0, "ge": 0.1, "le": 1.0}),
    "supply_pressure_bar": (BAR, {"gt": 0.0, "ge": 1.0, "le": 1000.0}),
    "density_kg_m3": (1.0, {"gt": 0.0, "ge": 500.0, "le": 2000.0}),
    "total_volume_m3": (1.0, {"gt": 0.0, "ge": 1e-9, "le": 1.0}),
    "mass_kg": (1.0, {"gt": 0.0, "ge": 1e-3, "le": 1e4}),
    "stroke_mm": (MM, {"gt": 0.0, "ge": 1.0, "le": 5000.0}),
    "bulk_modulus_pa": (1.0, {"gt": 0.0, "ge": 1e7, "le": 3e9}),
    "leakage_m5_per_n_s": (1.0, {"ge": 0.0, "le": 1e-8}),
    "damping_n_s_per_m": (1.0, {"ge": 0.0, "le": 1e7}),
    "spring_n_per_m": (1.0, {"ge": 0.0, "le": 1e9}),
    "rated_current_ma": (MA, {"gt": 0.0, "ge": 0.1, "le": 2000.0}),
    "spool_stroke_at_rated_mm": (MM, {"gt": 0.0, "ge": 1e-3, "le": 20.0}),
    "spool_time_constant_ms": (MS, {"gt": 0.0, "ge": 0.01, "le": 1000.0}),
    "valve_null_bias_ma": (MA, {"ge": -2000.0, "le": 2000.0}),
    "coulomb_friction_n": (1.0, {"ge": 0.0, "le": 1e6}),
    "static_friction_n": (1.0, {"ge": 0.0, "le": 1e6}),
    "stribeck_velocity_mm_s": (MM, {"gt": 0.0, "ge": 0.01, "le": 1000.0}),
    "friction_smoothing_mm_s": (MM, {"gt": 0.0, "ge": 0.01, "le": 1000.0}),
}
# The non-ideal parts of a rig may be left out: they default to the ideal valve and cylinder
# (engineering units).
_HYDRAULIC_DEFAULTS: dict[str, float] = {
    "valve_null_bias_ma": 0.0, "coulomb_friction_n": 0.0, "static_friction_n": 0.0,
    "stribeck_velocity_mm_s": 5.0, "friction_smoothing_mm_s": 2.0,
}
# The loop rate: below 50 Hz no loop can hold a servo valve (ms spool lag); above 20 kHz no
# host-side loop runs in Python. `rtctl hil --rate-hz` takes the same range.
LOOP_RATE_HZ_RANGE = (50.0, 20_000.0)


def _read_hydraulics(r: Reader, fallback: Mapping[str, float] | None) -> dict[str, float]:
    """SI values of every hydraulic key; keys absent from `r` take `fallback` (already SI)."""
    out: dict[str, float] = {}
    for key, (scale, bounds) in _HYDRAULIC_KEYS.items():
        if fallback is not None and not r.has(key):
            out[key] = fallback[key]
        elif key in _HYDRAULIC_DEFAULTS:
            out[key] = r.number(key, _HYDRAULIC_DEFAULTS[key], **bounds) * scale
        else:
            out[key] = r.number(key, **bounds) * scale
    if out["static_friction_n"] < out["coulomb_friction_n"]:
        raise r.error("static_friction_n", "must be >= coulomb_friction_n (breakaway >= sliding)")
    r.done()
    return out


def _hydraulic_params(v: Mapping[str, float]) -> HydraulicParams:
    """Derive w and Kv so that rated current gives the rated flow at P_L = 0."""
    xv_rated = v["spool_stroke_at_rated_mm"]
    w = v["rated_flow_l_min"] / (v["discharge_coeff"] * xv_rated
                                 * math.sqrt(v["supply_pressure_bar"] / v["density_kg_m3"]))
    return HydraulicParams(
        piston_area_m2=v["piston_area_m2"], discharge_coeff=v["discharge_coeff"],
        area_gradient_m=w, spool_gain_m_per_a=xv_rated / v["rated_current_ma"],
        supply_pressure_pa=v["supply_pressure_bar"], density_kg_m3=v["density_kg_m3"],
        total_volume_m3=v["total_volume_m3"], mass_kg=v["mass_kg"],
        bulk_modulus_pa=v["bulk_modulus_pa"], leakage_m5_per_n_s=v["leakage_m5_per_n_s"],
        damping_n_s_per_m=v["damping_n_s_per_m"], spring_n_per_m=v["spring_n_per_m"],
        rated_current_a=v["rated_current_ma"], spool_time_constant_s=v["spool_time_constant_ms"],
        stroke_m=v["stroke_mm"], valve_null_bias_a=v["valve_null_bias_ma"],
        coulomb_friction_n=v["coulomb_friction_n"], static_friction_n=v["static_friction_n"],
        stribeck_velocity_m_s=v["stribeck_velocity_mm_s"],
        friction_smoothing_m_s=v["friction_smoothing_mm_s"])


def _driver(r: Reader) -> DriverConfig:
    from rtctl.drivers.registry import DRIVER_NAMES, DriverOptionError, check_options

    name = r.string("type", "loopback", choices=DRIVER_NAMES)
    options = {k: v for k, v in r.data.items() if k != "type"}
    for k, v in options.items():
        r.raw(k)
        if not isinstance(v, (str, int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
            raise r.error(k, f"must be a string, number or boolean, got {v!r}")
    try:
        check_options(name, options)   # the backend's declared options and ranges; opens nothing
    except DriverOptionError as exc:
        raise r.error(exc.key, str(exc)) from None
    return DriverConfig(name, MappingProxyType(options))


def parse_config(data: Mapping[str, Any], source: str) -> Config:
    """Validate a parsed YAML mapping and convert it to SI."""
    from rtctl.controllers import parse_controller_section

    top = Reader(source, data)
    loop_r = top.section("loop", required=True)
    lo, hi = LOOP_RATE_HZ_RANGE
    loop = LoopConfig(rate_hz=loop_r.number("rate_hz", ge=lo, le=hi))
    loop_r.done()

    plant_values = _read_hydraulics(top.section("plant", required=True), None)
    model_values = _read_hydraulics(top.section("model"), plant_values)
    plant = _hydraulic_params(plant_values)
    model = _hydraulic_params(model_values)
    try:
        check_substeps(plant, loop.period_s)
    except ValueError as exc:
        raise top.error("plant", str(exc)) from None

    lim_r = top.section("limits", required=True)
    # The command can carry no more than the protocol's current field (drivers/protocol.py).
    limit = lim_r.number("current_limit_ma", gt=0.0, le=COMMAND.field("current").maximum / MA) * MA
    safe = lim_r.number("safe_current_ma", 0.0) * MA
    if abs(safe) > limit:
        raise lim_r.error("safe_current_ma", f"must lie within +-current_limit_ma ({limit / MA:g})")
    lim_r.done()
    limits = LimitsConfig(current_limit_a=limit, safe_current_a=safe)

    enc_r = top.section("encoder", required=True)
    encoder = EncoderParams(
        resolution_m=enc_r.number("resolution_mm", ge=1e-6, le=10.0) * MM,
        noise_std_m=enc_r.number("noise_std_mm", 0.0, ge=0.0, le=10.0) * MM,
        delay_samples=enc_r.integer("delay_samples", 0, ge=0, le=1000),
        seed=enc_r.integer("seed", 0, ge=0, le=2**63 - 1))
    enc_r.done()

    ctl_r = top.section("controllers", required=True)
    controllers = {name: parse_controller_section(name, ctl_r.section(name))
                   for name in list(ctl_r.data)}
    driver = _driver(top.section("driver"))
    uncertainty = parse_uncertainty(top.section("uncertainty"))
    # Sections owned by other modules are validated where they are used, but must be named here.
    for name in ("daemon", "safety", "telemetry"):
        top.raw(name, None)
    top.done()
    return Config(source=source, loop=loop, limits=limits, plant=plant, model=model,
                  encoder=encoder, controllers=MappingProxyType(controllers), driver=driver,
                  uncertainty=uncertainty, raw=MappingProxyType(dict(data)))


def _merge(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """`overlay` on top of `base`: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _load_with_extends(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The file's mapping, on top of the file its `extends:` key names (relative to it)."""
    data = dict(load_yaml(path))
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: extends: must be a file name, got {parent!r}")
    base_path = (path.parent / parent).resolve()
    if base_path in seen:
        raise ConfigError(f"{path}: extends: {parent} includes itself")
    if not base_path.is_file():
        raise ConfigError(f"{path}: extends: {parent}: file not found")
    return _merge(_load_with_extends(base_path, (*seen, base_path)), data)


def load_config(path: str | Path) -> Config:
    """Load and validate a config file (and the file it `extends:`, if any).

    `path` is a file, or the name of a shipped config (`can-dsp.yaml`, `can-dsp`) when no
    such file exists where it points: see `resolve_config_path`.
    """
    p = resolve_config_path(path)
    return parse_config(_load_with_extends(p, (p.resolve(),)), str(p))


def configs_dir() -> Path:
    """The shipped configs: the `rtctl.configs` package data (`configs/` in a source checkout)."""
    from importlib.resources import files

    d = files("rtctl.configs")
    if not isinstance(d, Path):  # e.g. a zip import: the loaders need real files
        raise ConfigError(f"the shipped configs ({d}) are not on the file system; give --config FILE")
    return d


def shipped(directory: Path, name: str | Path) -> Path | None:
    """`directory/name` (or `name.yaml`) when `name` is a bare file name and that file exists."""
    p = Path(name)
    if p.name != str(name) or p.name in ("", ".", ".."):
        return None
    for candidate in (directory / p.name, directory / f"{p.name}.yaml"):
        if candidate.is_file():
            return candidate
    return None


def resolve_config_path(path: str | Path) -> Path:
    """The user's file when it exists (relative to the cwd), else a shipped config of that
    name, else `path` itself (which then fails with "file not found")."""
    p = Path(path)
    if p.exists():
        return p
    return shipped(configs_dir(), p) or p


def default_config_path() -> Path:
    return configs_dir() / "testbed.yaml"


__all__ += ["parse_config", "MM", "MA", "BAR", "MS", "resolve_config_path", "shipped", "LOOP_RATE_HZ_RANGE"]
