"""Figures in the manner of the paper's Figs. 7-11: reference and outputs, errors, currents."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rtctl.session import HilRun

LABELS = {"pid": "PID", "smc-sob": "SMC S-Ob", "smc-sdob": "SMC S/D-Ob"}
# One fixed colour per controller in every figure of a campaign.
COLORS = {"pid": "tab:blue", "smc-sob": "tab:orange", "smc-sdob": "tab:green"}


def plot_runs(runs: Sequence["HilRun"], path: str | Path, title: str | None = None) -> None:
    """One PNG: position (with the reference), tracking error, valve current, for each run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    first = runs[0].recorder
    axes[0].plot(first.column("t_s"), first.column("x_ref_m") * 1e3, "r-", lw=1.5, label="reference")
    for run in runs:
        rec = run.recorder
        t = rec.column("t_s")
        label = LABELS.get(run.controller, run.controller)
        axes[0].plot(t, rec.column("y_meas_m") * 1e3, lw=1.0, label=label)
        axes[1].plot(t, (rec.column("x_ref_m") - rec.column("y_meas_m")) * 1e3, lw=1.0, label=label)
        axes[2].plot(t, rec.column("u_a") * 1e3, lw=0.8, label=label)
    axes[0].set_ylabel("position (mm)")
    axes[1].set_ylabel("error x_d - y (mm)")
    axes[2].set_ylabel("valve current (mA)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    scenario = runs[0].scenario
    fig.suptitle(title or f"{scenario.name}: {scenario.description} ({runs[0].rate_hz:g} Hz)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
