"""Scenarios: reference, disturbance, initial state and duration, one YAML file each.

The same scenario runs against any config. `load_scenario("step")` reads the shipped
`configs/scenarios/step.yaml` (package data, from any working directory); a path to a
file works too and wins over a shipped name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rtctl.core.params import DisturbanceParams
from rtctl import reference as refgen
from rtctl.core.resources import configs_dir, shipped
from rtctl.core.units import MM
from rtctl.core.schema import ConfigError, Reader, load_yaml

# Bounds on the scenario's times, rates and forces: a run is at most an hour; nothing the
# servo can follow is faster than 1 kHz; no water jet pushes a nozzle with more than a MN.
MAX_TIME_S = 3600.0
MAX_FREQUENCY_HZ = 1000.0
MAX_OMEGA_RAD_S = 2.0 * 3.141592653589793 * MAX_FREQUENCY_HZ
MAX_FORCE_N = 1e6
MAX_MULTISINE_COMPONENTS = 64
"""A multisine's tones: the loop samples every one each cycle (~0.3 us a tone, measured as
docs/daemon.md says), and 64 cost ~19 us, 4 % of the 500 us period at the envelope's top rate of
2 kHz; 2000 tones took 0.6 ms, more than a 1 kHz period, and the daemon faulted on
overruns. An identification excitation needs a tone a frequency decade or so (the shipped
`identify` scenario uses 9)."""
REFERENCE_TYPES = ("hold", "step", "minsnap-step", "prefilter-step", "sine", "chirp", "multisine", "setpoints",
                   "csv")
STEP_TYPES = ("step", "minsnap-step", "prefilter-step")   # references the step evaluation takes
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


def scenarios_dir() -> Path:
    """The shipped scenarios (package data `rtctl.configs.scenarios`)."""
    return configs_dir() / "scenarios"


def scenario_path(name_or_path: str) -> Path:
    """A path to a YAML file when it exists (the user's file wins), else a shipped scenario
    of that name (`step`, `step.yaml`), else the path itself (reported as not found)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    found = shipped(scenarios_dir(), p)
    if found is not None:
        return found
    if p.suffix in (".yaml", ".yml"):
        return p
    return scenarios_dir() / f"{name_or_path}.yaml"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def _tone(r: Reader, kind: str, spec: dict[str, Any]) -> None:
    """A sine's or a chirp's keys into `spec`."""
    spec["center_m"] = r.number("center_mm", ge=0.0) * MM
    spec["amplitude_m"] = r.number("amplitude_mm", ge=0.0) * MM
    if kind == "sine":
        spec["frequency_hz"] = r.number("frequency_hz", gt=0.0, le=MAX_FREQUENCY_HZ)
    else:
        spec["f0_hz"] = r.number("start_hz", gt=0.0, le=MAX_FREQUENCY_HZ)
        spec["f1_hz"] = r.number("end_hz", gt=0.0, le=MAX_FREQUENCY_HZ)
        spec["sweep_s"] = r.number("sweep_s", gt=0.0, le=MAX_TIME_S)
    spec["t0_s"] = r.number("start_s", 0.0, ge=0.0, le=MAX_TIME_S)
    spec["ramp_s"] = r.number("ramp_s", 0.0, ge=0.0, le=MAX_TIME_S)


def _setpoints(r: Reader, spec: dict[str, Any]) -> None:
    """A set-point list's keys into `spec`; its moves must not overlap (min_snap.Setpoints)."""
    times = r.numbers("times_s")
    positions = [x * MM for x in r.numbers("positions_mm")]
    if len(times) != len(positions):
        raise r.error("positions_mm", f"needs one entry per time ({len(times)}), got {len(positions)}")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise r.error("times_s", "must be strictly increasing")
    spec["times_s"], spec["positions_m"] = times, positions
    spec["transition_s"] = r.number("transition_s", gt=0.0, le=MAX_TIME_S)
    for a, b in zip(times, times[1:]):
        if b - a < spec["transition_s"]:
            raise r.error("times_s", f"set-points at {a:g} s and {b:g} s are closer than "
                                     f"transition_s ({spec['transition_s']:g} s)")


def _reference(r: Reader, base: Path) -> dict[str, Any]:
    kind = r.string("type", choices=REFERENCE_TYPES)
    spec: dict[str, Any] = {"type": kind}
    if kind == "hold":
        spec["x_m"] = r.number("position_mm", ge=0.0) * MM
    elif kind in STEP_TYPES:
        spec["x0_m"] = r.number("from_mm", ge=0.0) * MM
        spec["x1_m"] = r.number("to_mm", ge=0.0) * MM
        spec["t0_s"] = r.number("start_s", 0.0, ge=0.0, le=MAX_TIME_S)
        if kind == "step":
            pass
        elif kind == "minsnap-step":
            spec["duration_s"] = r.number("duration_s", gt=0.0, le=MAX_TIME_S)
        else:
            spec["omega_rad_s"] = r.number("omega_rad_s", gt=0.0, le=MAX_OMEGA_RAD_S)
    elif kind in ("sine", "chirp"):
        _tone(r, kind, spec)
    elif kind == "multisine":
        spec["center_m"] = r.number("center_mm", ge=0.0) * MM
        freqs = r.numbers("frequencies_hz")
        amps = r.numbers("amplitudes_mm")
        if len(freqs) > MAX_MULTISINE_COMPONENTS:
            raise r.error("frequencies_hz", f"{len(freqs)} tones, more than the {MAX_MULTISINE_COMPONENTS} "
                                            "a cycle has time for")
        if not freqs or len(freqs) != len(amps):
            raise r.error("amplitudes_mm", f"needs one entry per frequency ({len(freqs)}), got {len(amps)}")
        if any(not 0.0 < f <= MAX_FREQUENCY_HZ for f in freqs):
            raise r.error("frequencies_hz", f"must all lie in (0, {MAX_FREQUENCY_HZ:g}] Hz")
        if any(not (a >= 0.0 and math.isfinite(a)) for a in amps):
            raise r.error("amplitudes_mm", "must all be >= 0")
        spec["frequencies_hz"] = freqs
        spec["amplitudes_m"] = [a * MM for a in amps]
        spec["t0_s"] = r.number("start_s", 0.0, ge=0.0, le=MAX_TIME_S)
        spec["ramp_s"] = r.number("ramp_s", 0.0, ge=0.0, le=MAX_TIME_S)
        # The reference's extremes, for the stroke check of load_scenario.
        spec["x_min_m"] = spec["center_m"] - sum(spec["amplitudes_m"])
        spec["x_max_m"] = spec["center_m"] + sum(spec["amplitudes_m"])
    elif kind == "setpoints":
        _setpoints(r, spec)
    else:  # csv
        path = Path(r.string("path"))
        spec["path"] = str(path if path.is_absolute() else base / path)
        spec["omega_rad_s"] = r.number("omega_rad_s", gt=0.0, le=MAX_OMEGA_RAD_S)
        try:  # read here, so that a bad profile is a scenario error before any run
            times, spec["positions_m"] = refgen.read_profile_csv(Path(spec["path"]))
        except ValueError as exc:
            raise r.error("path", str(exc)) from None
        if times[-1] - times[0] > MAX_TIME_S:
            raise r.error("path", f"the profile spans {times[-1] - times[0]:g} s, more than {MAX_TIME_S:g} s")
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
    if kind == "chirp":
        return refgen.Chirp(spec["center_m"], spec["amplitude_m"], spec["f0_hz"], spec["f1_hz"], spec["sweep_s"],
                            spec["t0_s"], spec["ramp_s"])
    if kind == "multisine":
        return refgen.MultiSine(spec["center_m"], spec["amplitudes_m"], spec["frequencies_hz"],
                                spec["t0_s"], spec["ramp_s"])
    if kind == "setpoints":
        return refgen.Setpoints(spec["times_s"], spec["positions_m"], spec["transition_s"])
    return refgen.CsvProfile(spec["path"], omega_rad_s=spec["omega_rad_s"], dt_s=dt_s)


def _disturbance(r: Reader) -> DisturbanceParams:
    d = DisturbanceParams(
        constant_n=r.number("constant_n", 0.0, ge=-MAX_FORCE_N, le=MAX_FORCE_N),
        sine_amplitude_n=r.number("sine_amplitude_n", 0.0, ge=0.0, le=MAX_FORCE_N),
        sine_frequency_hz=r.number("sine_frequency_hz", 0.0, ge=0.0, le=MAX_FREQUENCY_HZ),
        turbulence_rms_n=r.number("turbulence_rms_n", 0.0, ge=0.0, le=MAX_FORCE_N),
        turbulence_bandwidth_hz=r.number("turbulence_bandwidth_hz", 1.0, gt=0.0, le=MAX_FREQUENCY_HZ),
        step_n=r.number("step_n", 0.0, ge=-MAX_FORCE_N, le=MAX_FORCE_N),
        step_time_s=r.number("step_time_s", 0.0, ge=0.0, le=MAX_TIME_S),
        # finite: an impulse (the step gone again after this long); absent: a step
        step_duration_s=(r.number("step_duration_s", gt=0.0, le=MAX_TIME_S) if r.has("step_duration_s")
                         else math.inf),
        seed=r.integer("seed", 0, ge=0, le=2**32 - 1))
    r.done()
    return d


def _positions(x0_m: float, reference: dict[str, Any]) -> list[tuple[str, float]]:
    """(key, position m) of every place the scenario sends or starts the piston."""
    out = [("initial_position_mm", x0_m)]
    for k, v in reference.items():
        if k.startswith("x") and k.endswith("_m"):
            out.append((f"reference.{k}", v))
    if reference["type"] in ("sine", "chirp"):
        c, a = reference["center_m"], reference["amplitude_m"]
        out += [("reference.center_mm - amplitude_mm", c - a), ("reference.center_mm + amplitude_mm", c + a)]
    for i, x in enumerate(reference.get("positions_m", ())):
        key = f"reference.positions_mm[{i}]" if reference["type"] == "setpoints" else f"reference.path (row {i + 1})"
        out.append((key, x))
    return out


def load_scenario(name_or_path: str, stroke_m: float | None = None) -> Scenario:
    """Load and validate a scenario; `stroke_m` bounds the positions when given."""
    path = scenario_path(name_or_path)
    if not path.exists() and path.parent == scenarios_dir():
        raise ConfigError(f"unknown scenario {name_or_path!r}; choose one of {', '.join(scenario_names())} "
                          "or give a path to a YAML file")
    top = Reader(path, load_yaml(path))
    name = top.string("name", path.stem)
    description = top.string("description", "")
    duration = top.number("duration_s", gt=0.0, le=MAX_TIME_S)
    x0 = top.number("initial_position_mm", ge=0.0) * MM
    reference = _reference(top.section("reference", required=True), path.parent)
    disturbance = _disturbance(top.section("disturbance"))
    ev = top.section("evaluation", required=True)
    evaluation = ev.string("kind", choices=EVALUATIONS)
    final_window = ev.number("final_window_s", 0.5, gt=0.0, le=MAX_TIME_S)
    tracking_from = ev.number("from_s", 0.0, ge=0.0, le=MAX_TIME_S)
    ev.done()
    top.done()
    step = None
    if evaluation == "step":
        if reference["type"] not in STEP_TYPES:
            raise top.error("evaluation.kind", f"step evaluation needs a {', '.join(STEP_TYPES)} reference")
        step = StepSpec(reference["t0_s"], reference["x0_m"], reference["x1_m"])
        if final_window >= duration - reference["t0_s"]:
            raise top.error("evaluation.final_window_s", "must be shorter than the time after the step")
    if stroke_m is not None:
        for key, value in _positions(x0, reference):
            if not 0.0 <= value <= stroke_m:
                raise ConfigError(f"{path}: {key}: must lie within the stroke 0..{stroke_m / MM:g} mm")
    return Scenario(name=name, source=str(path), description=description, duration_s=duration,
                    initial_position_m=x0, reference=reference, disturbance=disturbance,
                    evaluation=evaluation, step=step, final_window_s=final_window,
                    tracking_from_s=tracking_from)
