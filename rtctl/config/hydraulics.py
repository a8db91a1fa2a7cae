"""The `plant:` and `model:` sections: a servo valve and cylinder in engineering units -> SI.

`plant` is the simulated truth; `model` is what the controllers are designed on: every key
of `plant` may be given there, and a key left out takes the plant's value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from rtctl.config.parsed import Parsed
from rtctl.core.params import HydraulicParams, check_substeps
from rtctl.core.schema import Reader
from rtctl.core.units import BAR, L_MIN, MA, MM, MS

__all__ = ["HYDRAULIC_KEYS", "HYDRAULIC_DEFAULTS", "hydraulic_params", "read_hydraulics"]

# key -> (SI scale, bounds as Reader.number kwargs). The bounds are what an electro-hydraulic
# servo of any size this controller could drive can physically have (a 1 mm^2 to 0.1 m^2
# piston, 1-1000 bar, mineral oil to water-glycol, a gram to ten tonnes moving): they catch
# a mistyped exponent, not an unusual design ("gt": 0 first, so a sign error reads as one).
# How stiff the whole set is, is checked against the loop period by the plant's sub-step
# bound (rtctl.core.params.check_substeps).
HYDRAULIC_KEYS: dict[str, tuple[float, dict[str, float]]] = {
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
HYDRAULIC_DEFAULTS: dict[str, float] = {
    "valve_null_bias_ma": 0.0, "coulomb_friction_n": 0.0, "static_friction_n": 0.0,
    "stribeck_velocity_mm_s": 5.0, "friction_smoothing_mm_s": 2.0,
}


def read_hydraulics(r: Reader) -> dict[str, float]:
    """SI values of every hydraulic key of `r`; the optional ones take their defaults."""
    out: dict[str, float] = {}
    for key, (scale, bounds) in HYDRAULIC_KEYS.items():
        if key in HYDRAULIC_DEFAULTS:
            out[key] = r.number(key, HYDRAULIC_DEFAULTS[key], **bounds) * scale
        else:
            out[key] = r.number(key, **bounds) * scale
    if out["static_friction_n"] < out["coulomb_friction_n"]:
        raise r.error("static_friction_n", "must be >= coulomb_friction_n (breakaway >= sliding)")
    r.done()
    return out


def hydraulic_params(v: Mapping[str, float]) -> HydraulicParams:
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


def parse_plant(r: Reader, parsed: Parsed) -> HydraulicParams:
    """`plant:`, checked against the loop period by the plant's sub-step bound."""
    plant = hydraulic_params(read_hydraulics(r))
    try:
        check_substeps(plant, parsed["loop"].period_s)
    except ValueError as exc:
        raise r.error(None, str(exc)) from None
    return plant


def parse_model(r: Reader, parsed: Parsed) -> HydraulicParams:
    """`model:`: the plant's keys (already checked) overridden by the ones given here."""
    merged = Reader(r.file, {**parsed.data["plant"], **r.data}, r.prefix)
    return hydraulic_params(read_hydraulics(merged))
