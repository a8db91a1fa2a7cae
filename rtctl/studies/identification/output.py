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


def plot_residuals(result: FitResult, out_dir: str | Path, footer: str = "") -> list[str]:
    """Residual plots (over time, histogram) and, with a validation log, its measured and
    simulated positions overlaid with their difference; each with `footer` (provenance)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tr = result.residual_trace
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.4))
    axes[0].plot(tr["t_s"], tr["residual_m"] / MM, ".", ms=1)
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("residual (mm)")
    axes[0].set_title(f"fit residual, {result.segments} segments: {result.residual_rms_m * 1e6:.3g} um RMS")
    axes[1].hist(tr["residual_m"] / MM, bins=80)
    axes[1].set_xlabel("residual (mm)")
    axes[1].set_ylabel("samples")
    files = [_save(plt, fig, out / "residuals.png", footer)]
    if result.validation:
        files.append(_save(plt, _validation_figure(plt, result), out / "validation.png", footer))
    return files


def _validation_figure(plt, result: FitResult) -> Any:
    """Measured and simulated position of each validation simulation, and their difference."""
    import numpy as np

    v = result.validation["trace"]
    n = int(v.get("segment_length", len(v["t_s"])))
    t, ys, yp, err = (np.asarray(v[k]).reshape(-1, n) for k in ("t_s", "measured_m", "simulated_m", "error_m"))
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.0), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for i in range(t.shape[0]):   # each simulation on its own, started from the measured position
        axes[0].plot(t[i], ys[i] / MM, color="black", lw=1.6, label="measured" if i == 0 else None)
        axes[0].plot(t[i], yp[i] / MM, color="#0072B2", lw=0.9, ls="--", label="simulated" if i == 0 else None)
        axes[1].plot(t[i], err[i] / MM, color="#D55E00", lw=0.8)
    axes[0].set_ylabel("position (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].axhline(0.0, color="black", lw=0.6)
    axes[1].set_ylabel("simulated - measured (mm)")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"validation on {Path(result.validation['log']).name}: fit "
                      f"{result.validation['fit_percent']:.2f} %, {t.shape[0]} simulations of "
                      f"{result.validation['segment_s']:g} s from the measured position", fontsize=10)
    return fig


def _save(plt, fig, path: Path, footer: str) -> str:
    from rtctl.studies.plotting import add_footer

    fig.tight_layout(rect=(0, 0.03, 1, 1))
    if footer:
        add_footer(fig, footer)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
