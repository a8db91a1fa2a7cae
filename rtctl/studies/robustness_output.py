"""The robustness campaign's files: the Markdown report, its figures (per scenario the
distribution of each metric over the uncertainty set beside the nominal figure, and each
metric against the drawn parameters) and the samples CSV. The numbers are
rtctl/studies/robustness_report.py's."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rtctl.studies.plotting import COLORS, LABELS, add_footer, axis_name, provenance
from rtctl.studies.robustness import Campaign, iter_runs
from rtctl.studies.metrics import BELOW_ONE_COUNT
from rtctl.studies.robustness_report import (COUNTS, METRICS, SCATTER, WORST_BY, Metric, fmt, markdown_table,
                                             metric_value)


def _axis(c: Campaign, scenario: str, pname: str) -> tuple[str, Callable[[Any], float]]:
    """A parameter's axis: its factor on the nominal value, or its value where the nominal is 0
    (null bias, noise, delay: a factor is undefined)."""
    if all(pname in v.factors for v in c.variants[scenario]):
        return f"{axis_name(pname).split(' (')[0]} (x nominal)", lambda v: v.factors[pname]
    return axis_name(pname), lambda v: v.values.get(pname, math.nan)


def write_samples_csv(c: Campaign, path: Path) -> None:
    """One row per run: scenario, controller, sample, each parameter's value, each metric."""
    keys = [m.key for m in METRICS] + [cnt.key for cnt in COUNTS]
    params = list(c.config.uncertainty.names)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "controller", "sample", *params, *keys])
        for sc, name, runs, _ in iter_runs(c):
            variants = {v.index: v for v in c.variants[sc.name]}
            for r in runs:
                v = variants[r["variant"]]
                w.writerow([sc.name, name, v.index, *(repr(v.values.get(p, "")) for p in params),
                            *("" if r.get(k) is None else r.get(k) for k in keys)])


def _plot_metrics(agg: dict[str, Any], scenario: str) -> list[Metric]:
    keys = set()
    for e in agg["results"]:
        if e["scenario"] == scenario:
            keys |= set(e["metrics"])
    return [m for m in METRICS if m.key in keys]


def write_figures(c: Campaign, agg: dict[str, Any], out: Path,
                  progress: Callable[[int, int, str], None] | None = None) -> list[Path]:
    """Per scenario: each metric's distribution per controller (empirical CDF, log scale where
    it spans decades, the encoder count marked), and each metric against each parameter;
    `progress(done, total, name)` after each figure (drawing them takes tens of seconds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    jobs: list[Callable[[], Path]] = []
    for sc in c.scenarios:
        ms = _plot_metrics(agg, sc.name)
        if not ms:
            continue
        jobs.append(lambda sc=sc, ms=ms: _distribution_figure(plt, c, sc.name, ms, agg["resolution_mm"], out))
        jobs += [lambda sc=sc, m=m: _scatter_figure(plt, c, sc.name, m, agg["resolution_mm"], out)
                 for m in ms if m.key in SCATTER]
    paths = []
    for job in jobs:
        paths.append(job())
        if progress is not None:
            progress(len(paths), len(jobs), paths[-1].name)
    return paths


def _distribution_figure(plt, c: Campaign, scenario: str, ms: list[Metric], res: float,
                         out: Path) -> Path:
    """One panel a metric: the empirical CDF of each controller, its nominal value dotted."""
    fig, axes = plt.subplots(len(ms), 1, figsize=(8, 2.6 * len(ms)), squeeze=False)
    for ax, m in zip(axes[:, 0], ms):
        for name in c.controllers:
            vals = np.sort([metric_value(r, m.key) for r in c.runs[(scenario, name)]])
            vals = vals[np.isfinite(vals)]
            if vals.size == 0:
                continue
            ax.step(vals, np.arange(1, vals.size + 1) / len(c.runs[(scenario, name)]), where="post",
                    color=COLORS.get(name), label=LABELS.get(name, name))
            nom = c.nominal[(scenario, name)].get(m.key)
            if nom is not None:
                ax.axvline(nom, color=COLORS.get(name), ls=":", lw=1)
        _log_if_wide(ax, m, c, scenario)
        if m.length:
            ax.axvline(res, color="k", ls="--", lw=0.8, label="1 encoder count")
        ax.axhline(0.95, color="grey", lw=0.5)
        ax.set_xlabel(m.label)
        ax.set_ylabel("fraction of samples")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _save(plt, fig, f"{scenario}: distribution over {c.samples} samples (dotted: nominal plant)",
                 out / f"{scenario}-distribution.png", dpi=110, footer=_footer(c))


def _scatter_figure(plt, c: Campaign, scenario: str, m: Metric, res: float, out: Path) -> Path:
    """One panel an uncertain parameter: the metric of every run against the parameter's value."""
    params = list(c.config.uncertainty.names)
    variants = {v.index: v for v in c.variants[scenario]}
    ncol = 4
    nrow = max(1, math.ceil(len(params) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    for ax, pname in zip(axes.flat, params):
        xlabel, xof = _axis(c, scenario, pname)
        for name in c.controllers:
            runs = c.runs[(scenario, name)]
            x = [xof(variants[r["variant"]]) for r in runs]
            y = [metric_value(r, m.key) for r in runs]
            ax.scatter(x, y, s=6, alpha=0.6, color=COLORS.get(name), label=LABELS.get(name, name))
        ax.set_xlabel(xlabel, fontsize=8)
        ax.tick_params(labelsize=7)
        _log_if_wide(ax, m, c, scenario, axis="y")
        if m.length:
            ax.axhline(res, color="k", ls="--", lw=0.6)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(params):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6)
    return _save(plt, fig, f"{scenario}: {m.label} against each parameter",
                 out / f"{scenario}-{m.key}-vs-parameters.png", dpi=100, footer=_footer(c))


def _footer(c: Campaign) -> str:
    return provenance(c.config.source, f"{c.samples} samples, seed {c.seed}")


def _save(plt, fig, title: str, path: Path, dpi: int, footer: str = "") -> Path:
    """Title the figure above its panels (the layout keeps clear of it), the provenance below,
    write it to `path` and free it."""
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    if footer:
        add_footer(fig, footer)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _log_if_wide(ax, m: Metric, c: Campaign, scenario: str, axis: str = "x") -> None:
    vals = np.array([metric_value(r, m.key) for name in c.controllers for r in c.runs[(scenario, name)]])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size and vals.max() / vals.min() > 100.0:
        (ax.set_xscale if axis == "x" else ax.set_yscale)("log")


def markdown_report(c: Campaign, agg: dict[str, Any], figures: Sequence[Path], command: str) -> str:
    lines = [f"# Robustness campaign: {', '.join(agg['scenarios'])}", "",
             f"`{command}`", "",
             f"{agg['samples']} Latin-hypercube samples (seed {agg['seed']}) of the uncertainty set of "
             f"`{agg['config']}`, {agg['rate_hz']:g} Hz. The controllers keep the config's nominal model; "
             "only the simulated plant, encoder and disturbance vary. Percentiles are sample values "
             "(95 % of the samples do not exceed p95); position figures below one encoder count "
             f"({agg['resolution_mm']:g} mm) show as \"{BELOW_ONE_COUNT}\".", "",
             "## The set", "", "| parameter | range | basis |", "|---|---|---|"]
    for r in agg["uncertainty"]:
        kind = "x nominal" if r["kind"] == "factor" else "(absolute)"
        lines.append(f"| {r['parameter']} | {r['low']:g} .. {r['high']:g} {kind} | {r['basis']} |")
    lines += ["", "## Results", "", markdown_table(agg), ""]
    na = sorted({k for e in agg["results"] for k in e["not_available"]})
    if na:
        lines += [f"Not available in these runs' summaries: {', '.join(na)}.", ""]
    lines += ["## Worst samples", "",
              f"Ranked by a runaway or fault first, then {WORST_BY}. Rerun one with "
              "`rtctl robustness --variant K` (same --samples and --seed), or write it as a config "
              "with `--write-variant K FILE`.", ""]
    for e in agg["results"]:
        w = e["worst"]
        facs = ", ".join(f"{k} {v:.3g}" for k, v in w["factors"].items())
        what = f"runaway ({w['runaway'].get('cause')})" if w["runaway"] else (
            f"fault ({w['fault']})" if w["fault"] else f"{WORST_BY} {fmt(w['value'], True, agg['resolution_mm'])}")
        lines.append(f"* {e['scenario']} / {LABELS.get(e['controller'], e['controller'])}: sample "
                     f"{w['sample']}, {what}; factors: {facs}")
    lines += ["", "## Figures", ""]
    for p in figures:
        lines.append(f"![{p.stem}]({p.name})")
    lines.append("")
    return "\n".join(lines)


def write_report(c: Campaign, agg: dict[str, Any], out_dir: str | Path, command: str,
                 progress: Callable[[int, int, str], None] | None = None) -> list[Path]:
    """report.md, campaign.json, samples.csv and the figures in out_dir."""
    from rtctl.core.text import dump_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = write_figures(c, agg, out, progress)
    (out / "campaign.json").write_text(dump_json(agg) + "\n", encoding="utf-8")
    write_samples_csv(c, out / "samples.csv")
    (out / "report.md").write_text(markdown_report(c, agg, figures, command), encoding="utf-8")
    return [out / "report.md", out / "campaign.json", out / "samples.csv", *figures]
