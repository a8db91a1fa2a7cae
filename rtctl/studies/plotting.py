"""Figures in the manner of the paper's Figs. 7-11: reference and outputs, errors, currents,
and on runs with a disturbance the force and the observers' estimate of d.

Every figure draws a controller in the same colour (`COLORS`), the reference dashed on
top of the outputs (where the SMCs track it would be hidden underneath), and names the
rtctl version, config and scenario in its lower corner. matplotlib is the optional
`[plot]` extra: `require_matplotlib` says so in one line before any run starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rtctl.core.units import MA, MM

if TYPE_CHECKING:
    from rtctl.config import Config
    from rtctl.studies.hil_run import HilRun

LABELS = {"pid": "PID", "smc-sob": "SMC S-Ob", "smc-sdob": "SMC S/D-Ob"}
# One colour per controller in every figure (colour-blind safe: Okabe-Ito).
COLORS = {"pid": "#0072B2", "smc-sob": "#E69F00", "smc-sdob": "#009E73"}
REFERENCE_STYLE = {"color": "black", "ls": (0, (5, 3)), "lw": 1.3, "zorder": 10}
_OTHER = "#CC79A7"


def require_matplotlib(option: str) -> None:
    """ConfigError (exit 2, one line) when matplotlib is not installed."""
    from rtctl.core.extras import require

    require("plot", option)


def provenance(config_source: str | Path | None = None, *parts: str) -> str:
    """The line every figure carries: rtctl's version, the config (name and SHA-256), then `parts`."""
    from rtctl import __version__

    out = [f"rtctl {__version__}"]
    if config_source is not None:
        from rtctl.telemetry.logfile import sha256_of

        src = Path(config_source)
        digest = f" sha256 {sha256_of(src)[:12]}" if src.is_file() else ""
        out.append(f"config {src.name}{digest}")
    return " | ".join([*out, *parts])


# config-key unit suffixes -> the unit a reader expects on an axis
_UNITS = (("_m5_per_n_s", "m$^5$/(N s)"), ("_n_s_per_m", "N s/m"), ("_n_per_m", "N/m"), ("_l_min", "L/min"),
          ("_m3", "m$^3$"), ("_m2", "m$^2$"), ("_kg_m3", "kg/m$^3$"), ("_ma", "mA"), ("_mm", "mm"), ("_ms", "ms"),
          ("_pa", "Pa"), ("_bar", "bar"), ("_kg", "kg"), ("_n", "N"), ("_samples", "periods"), ("_factor", ""))


def axis_name(key: str) -> str:
    """A config key as an axis label: `rated_flow_l_min` -> `rated flow (L/min)`."""
    for suffix, unit in sorted(_UNITS, key=lambda su: -len(su[0])):
        if key.endswith(suffix):
            name = key[: -len(suffix)].replace("_", " ")
            return f"{name} ({unit})" if unit else name
    return key.replace("_", " ")


def add_footer(fig, text: str) -> None:
    """`text` in the lower right corner, below the axes (lay the figure out with bottom room)."""
    fig.text(0.985, 0.004, text, ha="right", va="bottom", fontsize=7, color="0.35")


def _corner_text(runs: Sequence["HilRun"], config: "Config | None") -> str:
    scen = runs[0].scenario
    return provenance(None if config is None else config.source, f"scenario {Path(scen.source).name}",
                      f"{runs[0].rate_hz:g} Hz")


def _has_force(runs: Sequence["HilRun"]) -> bool:
    for run in runs:
        f = run.recorder.column("force_n")
        if np.isfinite(f).any() and np.nanmax(np.abs(f)) > 0.0:
            return True
    return False


def _d_hat(run: "HilRun") -> np.ndarray | None:
    rec = run.recorder
    if "d_hat_m_s3" not in rec.columns:
        return None
    d = rec.column("d_hat_m_s3")
    return d if np.isfinite(d).any() and np.nanmax(np.abs(d)) > 0.0 else None


def plot_runs(runs: Sequence["HilRun"], path: str | Path, title: str | None = None,
              config: "Config | None" = None) -> None:
    """One PNG of `build_figure`."""
    import matplotlib.pyplot as plt

    fig = build_figure(runs, title, config)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_figure(runs: Sequence["HilRun"], title: str | None = None, config: "Config | None" = None):
    """Position with the reference, tracking error, valve current for each run; with a
    disturbance the force and, for controllers with a disturbance observer, d^ beside the d the
    logged force gives (rtctl.controllers.model.disturbance_m_s3 on the config's plant)."""
    require_matplotlib("plotting")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    show_force = _has_force(runs)
    d_hats = {run.controller: d for run in runs if (d := _d_hat(run)) is not None}
    # one error panel a controller: PID's 22 mm beside the SMCs' 0.05 mm would flatten theirs
    n_err = len(runs)
    n = 2 + n_err + int(show_force) + int(bool(d_hats))
    heights = [2.6] + [1.5 if n_err > 1 else 2.6] * n_err + [2.6] * (n - 1 - n_err)
    fig, axes = plt.subplots(n, 1, figsize=(9, sum(heights) + 0.8), sharex=True,
                             gridspec_kw={"height_ratios": heights})
    _plot_tracking(axes[0], axes[1:1 + n_err], axes[1 + n_err], runs)
    first = runs[0].recorder
    t0 = first.column("t_s")
    i = 2 + n_err
    if show_force:
        ax = axes[i]
        ax.plot(t0, first.column("force_n"), color="#D55E00", lw=0.9, label=r"disturbance force $F_d$")
        ax.set_ylabel("force (N)")
        i += 1
    if d_hats:
        _plot_d_hat(axes[i], runs, d_hats, config if show_force else None)
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    scenario = runs[0].scenario
    fig.suptitle(title or f"{scenario.name}: {scenario.description} ({runs[0].rate_hz:g} Hz)", fontsize=10)
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    add_footer(fig, _corner_text(runs, config))
    return fig


def _plot_tracking(ax_pos, err_axes, ax_cur, runs: Sequence["HilRun"]) -> None:
    """Position with the reference; each run's tracking error on its own axis (its own scale);
    the valve currents."""
    for run, ax_err in zip(runs, err_axes):
        rec = run.recorder
        t = rec.column("t_s")
        label = LABELS.get(run.controller, run.controller)
        color = COLORS.get(run.controller, _OTHER)
        ax_pos.plot(t, rec.column("y_meas_m") / MM, color=color, lw=1.1, label=label)
        ax_err.plot(t, (rec.column("x_ref_m") - rec.column("y_meas_m")) / MM, color=color, lw=1.0, label=label)
        ax_err.axhline(0.0, color="black", lw=0.6, zorder=1)
        err_label = r"error $x_d - y$ (mm)" if len(runs) == 1 else f"{label}\n" r"$x_d - y$ (mm)"
        ax_err.set_ylabel(err_label, fontsize=9)
        ax_cur.plot(t, rec.column("u_a") / MA, color=color, lw=0.8, label=label)
    first = runs[0].recorder
    ax_pos.plot(first.column("t_s"), first.column("x_ref_m") / MM, label="reference", **REFERENCE_STYLE)
    ax_pos.set_ylabel("position (mm)")
    ax_cur.set_ylabel("valve current (mA)")


def _plot_d_hat(ax, runs: Sequence["HilRun"], d_hats: dict[str, np.ndarray],
                config: "Config | None") -> None:
    """Each observer's d^; with a config (and a logged force) the d that force gives."""
    first = runs[0].recorder
    t0 = first.column("t_s")
    if config is not None:
        from rtctl.controllers.model import disturbance_m_s3

        f = first.column("force_n")
        d_true = disturbance_m_s3(config.plant, f, np.gradient(f, t0))
        ax.plot(t0, d_true, color="0.55", lw=0.7, label=r"$d$ from $F_d$ (model)", zorder=2)
    lo = min(float(np.nanmin(d)) for d in d_hats.values())
    hi = max(float(np.nanmax(d)) for d in d_hats.values())
    for run in runs:
        if run.controller in d_hats:
            ax.plot(run.recorder.column("t_s"), d_hats[run.controller], color=COLORS.get(run.controller, _OTHER),
                    lw=1.1, label=r"$\hat d$ " + LABELS.get(run.controller, run.controller), zorder=5)
    pad = 0.25 * (hi - lo) + 1e-12
    ax.set_ylim(lo - pad, hi + pad)   # the d of a force step is a spike; the estimate is the point
    ax.set_ylabel(r"$d$, $\hat d$ (m/s$^3$)")
