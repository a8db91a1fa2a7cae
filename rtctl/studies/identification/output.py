"""What `rtctl identify` writes: the config overlay with the identified model, and plots."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rtctl.studies.identification.checks import wider_than_prior
from rtctl.studies.identification.fit import DELAY_KEY, FitResult
from rtctl.core.resources import extends_reference, resolve_config_path
from rtctl.core.units import MM

NARROW_SIGMAS = 3.0   # the narrowed uncertainty set spans the identified value +- 3 standard errors


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def overlay_text(result: FitResult, base_config: str | Path, out_path: str | Path,
                 base_uncertainty: Any) -> str:
    """A config that `extends:` the base and puts the identified values in `model:` (what the
    controllers believe) and `plant:` (the simulated rig), with `uncertainty:` narrowed to
    +-3 combined standard errors (fit + held parameters) around them."""
    rel = extends_reference(resolve_config_path(base_config), Path(out_path).resolve().parent)
    kinds = {r.name: r.kind for r in base_uncertainty.ranges}
    keys = [k for k in result.names if k != DELAY_KEY]
    delay = result.values[DELAY_KEY]
    lines = [
        f"# Identified by `rtctl identify` from {result.source} ({result.segments} segments,",
        f"# residual {result.residual_rms_m * 1e6:.3g} um RMS"
        + (f", validation fit {result.validation['fit_percent']:.2f} % on {result.validation['log']}"
           if result.validation else ", not validated on a second log") + ").",
        "# Values +- one standard error: the fit's (segment-clustered) and the share of the",
        "# parameters held at the base config's values, over its uncertainty set.",
        f"extends: {rel}",
        "",
        "model:       # what the controllers believe: the identified rig",
    ]
    # the breakaway friction follows the sliding one (same ratio as the base config)
    static = ([f"  static_friction_n: {_fmt(result.params.static_friction_n)}"]
              if "coulomb_friction_n" in keys else [])
    for k in keys:
        lines.append(f"  {k}: {_fmt(result.values[k])}   # +- {_fmt(result.total_se(k))}")
    lines += static
    lines.append("plant:       # the simulated rig of rtctl hil / rtctl robustness: the same")
    for k in keys:
        lines.append(f"  {k}: {_fmt(result.values[k])}")
    lines += static
    lines += ["encoder:",
              f"  delay_samples: {max(0, int(round(delay)))}   # identified {delay:.3g} +- "
              f"{result.total_se(DELAY_KEY):.2g} periods (encoder + link)",
              "", "uncertainty: # narrowed around the identified values: +-3 standard errors"]
    basis = (f"rtctl identify on {Path(result.source).name}: +-{NARROW_SIGMAS:g} standard errors "
             "(fit and held parameters)")
    wider = wider_than_prior(result, base_uncertainty, NARROW_SIGMAS)
    for k, why in wider.items():
        lines.append(f"  # {k}: {why}")
    for k in [k for k in keys if k not in wider]:
        v, s = result.values[k], NARROW_SIGMAS * result.total_se(k)
        if kinds.get(k, "factor") == "factor" and v != 0.0:
            lo, hi = max(0.0, 1.0 - s / abs(v)), 1.0 + s / abs(v)
            lines.append(f"  {k}: {{factor: [{_fmt(lo)}, {_fmt(hi)}], basis: \"{basis}\"}}")
        else:
            lo, hi = v - s, v + s
            if k != "valve_null_bias_ma":
                lo = max(lo, 0.0)
            lines.append(f"  {k}: {{range: [{_fmt(lo)}, {_fmt(hi)}], basis: \"{basis}\"}}")
    if DELAY_KEY in kinds and DELAY_KEY not in wider:
        d_lo = max(0, math.floor(delay - NARROW_SIGMAS * result.total_se(DELAY_KEY) + 0.5))
        d_hi = max(d_lo, math.floor(delay + NARROW_SIGMAS * result.total_se(DELAY_KEY) + 0.5))
        lines.append(f"  {DELAY_KEY}: {{range: [{d_lo}, {d_hi}], basis: \"{basis} (whole periods)\"}}")
    if result.not_identified:
        lines += ["", "# Held at the base config's values (the log cannot tell them):"]
        for k, info in result.not_identified.items():
            lines.append(f"#   {k}: {info['reason']}")
    return "\n".join(lines) + "\n"


def plot_residuals(result: FitResult, out_dir: str | Path) -> list[str]:
    """Residual plots: over time, histogram, and the validation error; returns the files."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    tr = result.residual_trace
    fig, axes = plt.subplots(2, 1, figsize=(9, 6))
    axes[0].plot(tr["t_s"], tr["residual_m"] / MM, ".", ms=1)
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("residual (mm)")
    axes[0].set_title(f"fit residual, {result.segments} segments: {result.residual_rms_m * 1e6:.3g} um RMS")
    axes[1].hist(tr["residual_m"] / MM, bins=80)
    axes[1].set_xlabel("residual (mm)")
    axes[1].set_ylabel("samples")
    fig.tight_layout()
    path = out / "residuals.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(str(path))
    if result.validation:
        v = result.validation["trace"]
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(v["t_s"], np.asarray(v["error_m"]) / MM, ".", ms=1)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("simulation error (mm)")
        ax.set_title(f"validation on {Path(result.validation['log']).name}: "
                     f"fit {result.validation['fit_percent']:.2f} %, {result.validation['segment_s']:g} s simulations")
        fig.tight_layout()
        path = out / "validation.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(str(path))
    return files
