"""One drawn rig of a campaign written out to rerun on its own: its config (the model pinned to
the nominal plant) and, when the disturbance is scaled, a scenario file per scenario
(`rtctl robustness --write-variant`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rtctl.config import Config
from rtctl.reference.scenario import Scenario
from rtctl.studies.robustness import plain
from rtctl.studies.uncertainty import Variant, apply_variant


def write_variant(config: Config, scenarios: Sequence[Scenario], variant: Variant,
                  path: str | Path) -> list[Path]:
    """Sample `variant` as files `rtctl hil --config` runs: the config with the variant's
    plant and encoder and the controllers' model pinned to the nominal plant (so `model: {}`
    does not follow the changed plant), and, when the disturbance is scaled, one scenario
    file per scenario beside it. Parameters agree with `apply_variant` to rounding."""
    import yaml

    path = Path(path)
    data = _variant_config(config, scenarios[0], variant)
    header = (f"# Sample {variant.index} of a robustness campaign on {config.source}: the plant, encoder"
              f"{' and disturbance' if 'disturbance_scale' in variant.values else ''} of that rig;\n"
              "# model: is the nominal plant the controllers were designed on.\n")
    factors = "".join(f"#   {k}: x{v:.6g}\n" for k, v in variant.factors.items())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "# factors:\n" + factors + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    written = [path]
    if "disturbance_scale" in variant.values:
        written += _write_scaled_scenarios(scenarios, variant, path)
    return written


def _variant_config(config: Config, scenario: Scenario, variant: Variant) -> dict[str, Any]:
    """The config's raw data with the variant's plant and encoder, the model pinned to the
    nominal plant, and no uncertainty set (the file is one rig, not a set)."""
    from rtctl.config import HYDRAULIC_KEYS
    from rtctl.studies.uncertainty import PARAMETERS, World
    from rtctl.core.units import L_MIN

    data = plain(config.raw)
    nominal_plant = dict(data.get("plant") or {})
    data["model"] = {**nominal_plant, **(data.get("model") or {})}
    cfg_v, _ = apply_variant(config, scenario, variant)
    world = World(cfg_v.plant, cfg_v.encoder, scenario.disturbance)
    plant = dict(nominal_plant)
    encoder = dict(data.get("encoder") or {})
    for name in variant.values:
        if name in HYDRAULIC_KEYS:
            plant[name] = PARAMETERS[name].get(world)
        elif name in ("noise_std_mm", "delay_samples"):
            encoder[name] = PARAMETERS[name].get(world)
    if "rated_flow_l_min" in variant.values or "supply_pressure_bar" in variant.values:
        # the config gives the flow at its own supply pressure: the variant's rated flow there
        plant["rated_flow_l_min"] = cfg_v.plant.rated_flow_m3_s / L_MIN
    if "coulomb_friction_n" in variant.values:
        plant["static_friction_n"] = cfg_v.plant.static_friction_n
    if "delay_samples" in encoder:
        encoder["delay_samples"] = int(encoder["delay_samples"])
    encoder["seed"] = cfg_v.encoder.seed
    data["plant"], data["encoder"] = plant, encoder
    data.pop("uncertainty", None)
    return data


def _write_scaled_scenarios(scenarios: Sequence[Scenario], variant: Variant, path: Path) -> list[Path]:
    """Each scenario with its disturbance forces scaled by the variant, beside `path`."""
    import yaml

    from rtctl.core.schema import load_yaml

    scale = variant.values["disturbance_scale"]
    written = []
    for sc in scenarios:
        raw = plain(load_yaml(sc.source))
        dist = dict(raw.get("disturbance") or {})
        for key in ("constant_n", "sine_amplitude_n", "turbulence_rms_n", "step_n"):
            if key in dist:
                dist[key] = dist[key] * scale
        raw["disturbance"] = dist
        ref = raw.get("reference") or {}
        if ref.get("type") == "csv" and not Path(ref["path"]).is_absolute():
            ref["path"] = str((Path(sc.source).parent / ref["path"]).resolve())
        p = path.with_name(f"{path.stem}-{sc.name}.yaml")
        p.write_text(f"# {sc.name} with the disturbance of sample {variant.index} (x{scale:.6g})\n"
                     + yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
        written.append(p)
    return written
