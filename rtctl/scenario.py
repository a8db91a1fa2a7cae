"""Scenarios: reference, disturbance, initial state and duration, one YAML file each.

The same scenario runs against any config. `load_scenario("step")` reads
`configs/scenarios/step.yaml`; a path to a file works too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rtctl.hil.params import DisturbanceParams
from rtctl import reference as refgen
from rtctl.config import MM, configs_dir
from rtctl.schema import ConfigError, Reader, load_yaml

REFERENCE_TYPES = ("hold", "step", "minsnap-step", "prefilter-step", "sine", "setpoints", "csv")
EVALUATIONS = ("step", "tracking")


@dataclass(frozen=True, slots=True)
class StepSpec:
    """What the step metrics need: when the step starts, from where, to where."""

    t_step_s: float
    y0_m: float
    target_m: float


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    source: str
    description: str
    duration_s: float
    initial_position_m: float
    reference: dict[str, Any]          # validated SI spec, built by `make_reference`
    disturbance: DisturbanceParams
    evaluation: str                    # "step" or "tracking"
    step: StepSpec | None
    final_window_s: float
    tracking_from_s: float


def scenario_path(name_or_path: str) -> Path:
    """A scenario name in configs/scenarios/, or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return configs_dir() / "scenarios" / f"{name_or_path}.yaml"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (configs_dir() / "scenarios").glob("*.yaml"))


def _reference(r: Reader, base: Path) -> dict[str, Any]:
    kind = r.string("type", choices=REFERENCE_TYPES)
    spec: dict[str, Any] = {"type": kind}
    if kind == "hold":
        spec["x_m"] = r.number("position_mm", ge=0.0) * MM
    elif kind in ("step", "minsnap-step", "prefilter-step"):
        spec["x0_m"] = r.number("from_mm", ge=0.0) * MM
        spec["x1_m"] = r.number("to_mm", ge=0.0) * MM
        spec["t0_s"] = r.number("start_s", 0.0, ge=0.0)
        if kind == "minsnap-step":
            spec["duration_s"] = r.number("duration_s", gt=0.0)
        elif kind == "prefilter-step":
            spec["omega_rad_s"] = r.number("omega_rad_s", gt=0.0)
    elif kind == "sine":
        spec["center_m"] = r.number("center_mm", ge=0.0) * MM
        spec["amplitude_m"] = r.number("amplitude_mm", ge=0.0) * MM
        spec["frequency_hz"] = r.number("frequency_hz", gt=0.0)
        spec["t0_s"] = r.number("start_s", 0.0, ge=0.0)
        spec["ramp_s"] = r.number("ramp_s", 0.0, ge=0.0)
    elif kind == "setpoints":
        times = r.numbers("times_s")
        positions = [x * MM for x in r.numbers("positions_mm")]
        if len(times) != len(positions):
            raise r.error("positions_mm", f"needs one entry per time ({len(times)}), got {len(positions)}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise r.error("times_s", "must be strictly increasing")
        spec["times_s"], spec["positions_m"] = times, positions
        spec["transition_s"] = r.number("transition_s", gt=0.0)
    else:  # csv
        path = Path(r.string("path"))
        spec["path"] = str(path if path.is_absolute() else base / path)
        spec["omega_rad_s"] = r.number("omega_rad_s", gt=0.0)
    r.done()
    return spec


def make_reference(spec: dict[str, Any], dt_s: float) -> refgen.Reference:
    """Build the reference generator a validated spec describes."""
    kind = spec["type"]
    if kind == "hold":
        return refgen.Setpoints([0.0], [spec["x_m"]], 1.0)
    if kind == "step":
        return refgen.RawStep(spec["x0_m"], spec["x1_m"], spec["t0_s"])
    if kind == "minsnap-step":
        return refgen.MinSnapStep(spec["x0_m"], spec["x1_m"], spec["t0_s"], spec["duration_s"])
    if kind == "prefilter-step":
        return refgen.PrefilterStep(spec["x0_m"], spec["x1_m"], spec["t0_s"], spec["omega_rad_s"], dt_s)
    if kind == "sine":
        return refgen.Sine(spec["center_m"], spec["amplitude_m"], spec["frequency_hz"],
                           spec["t0_s"], spec["ramp_s"])
    if kind == "setpoints":
        return refgen.Setpoints(spec["times_s"], spec["positions_m"], spec["transition_s"])
    return refgen.CsvProfile(spec["path"], omega_rad_s=spec["omega_rad_s"], dt_s=dt_s)


def _disturbance(r: Reader) -> DisturbanceParams:
    d = DisturbanceParams(
        constant_n=r.number("constant_n", 0.0),
        sine_amplitude_n=r.number("sine_amplitude_n", 0.0, ge=0.0),
        sine_frequency_hz=r.number("sine_frequency_hz", 0.0, ge=0.0),
        turbulence_rms_n=r.number("turbulence_rms_n", 0.0, ge=0.0),
        turbulence_bandwidth_hz=r.number("turbulence_bandwidth_hz", 1.0, gt=0.0),
        step_n=r.number("step_n", 0.0),
        step_time_s=r.number("step_time_s", 0.0, ge=0.0),
        seed=r.integer("seed", 0))
    r.done()
    return d


def load_scenario(name_or_path: str, stroke_m: float | None = None) -> Scenario:
    """Load and validate a scenario; `stroke_m` bounds the positions when given."""
    path = scenario_path(name_or_path)
    if not path.exists() and path.parent == configs_dir() / "scenarios":
        raise ConfigError(f"unknown scenario {name_or_path!r}; choose one of {', '.join(scenario_names())} "
                          "or give a path to a YAML file")
    top = Reader(path, load_yaml(path))
    name = top.string("name", path.stem)
    description = top.string("description", "")
    duration = top.number("duration_s", gt=0.0, le=3600.0)
    x0 = top.number("initial_position_mm", ge=0.0) * MM
    reference = _reference(top.section("reference", required=True), path.parent)
    disturbance = _disturbance(top.section("disturbance"))
    ev = top.section("evaluation", required=True)
    evaluation = ev.string("kind", choices=EVALUATIONS)
    final_window = ev.number("final_window_s", 0.5, gt=0.0)
    tracking_from = ev.number("from_s", 0.0, ge=0.0)
    ev.done()
    top.done()
    step = None
    if evaluation == "step":
        if reference["type"] not in ("step", "minsnap-step", "prefilter-step"):
            raise top.error("evaluation.kind",
                            "step evaluation needs a step, minsnap-step or prefilter-step reference")
        step = StepSpec(reference["t0_s"], reference["x0_m"], reference["x1_m"])
        if final_window >= duration - reference["t0_s"]:
            raise top.error("evaluation.final_window_s", "must be shorter than the time after the step")
    if stroke_m is not None:
        for key, value in (("initial_position_mm", x0),) + tuple(
                (f"reference.{k}", v) for k, v in reference.items() if k.startswith("x") and k.endswith("_m")):
            if not 0.0 <= value <= stroke_m:
                raise ConfigError(f"{path}: {key}: must lie within the stroke 0..{stroke_m / MM:g} mm")
    return Scenario(name=name, source=str(path), description=description, duration_s=duration,
                    initial_position_m=x0, reference=reference, disturbance=disturbance,
                    evaluation=evaluation, step=step, final_window_s=final_window,
                    tracking_from_s=tracking_from)
