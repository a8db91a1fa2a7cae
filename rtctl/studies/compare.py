"""The paper's experiments: every controller on the same plant, reference and disturbance."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rtctl.config import Config
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.studies.metrics import BELOW_ONE_COUNT, COUNT_KEYS
from rtctl.studies.paper import PAPER_RESULTS, paper_value
from rtctl.studies.plotting import LABELS, plot_runs
from rtctl.reference.scenario import Scenario
from rtctl.studies.hil_run import HilRun, run_hil
from rtctl.core.text import format_figure

# Rows of the comparison table, in order: the paper's metrics first (the reference's own rise
# time beside the controllers': no controller rises faster than the reference it tracks).
STEP_ROWS = ("rise_time_s", "reference_rise_time_s", "steady_state_error_mm", "rise_time_10_90_s",
             "time_to_98_s", "settling_time_s", "overshoot_mm", "max_abs_error_mm",
             "final_rms_error_mm", "final_p2p_error_mm", "iae_mm_s", "ise_mm2_s", "itae_mm_s2",
             "max_current_ma", "sum_abs_du_ma", "current_limit_fraction")
TRACKING_ROWS = ("max_abs_error_mm", "rms_error_mm", "final_rms_error_mm", "final_p2p_error_mm",
                 "iae_mm_s", "ise_mm2_s", "max_current_ma", "sum_abs_du_ma", "current_limit_fraction")
COUNT_ROWS = ("cycles", "overruns", "end_stop_hits", "soft_limit_contacts", "runaway", "fault")
NOT_SETTLED = "not settled"


def run_compare(config: Config, scenario: Scenario, *, rate_hz: float | None = None,
                controllers: Sequence[str] = CONTROLLER_NAMES) -> dict[str, HilRun]:
    return {name: run_hil(config, scenario, name, rate_hz=rate_hz) for name in controllers}


def rows_for(scenario: Scenario) -> tuple[str, ...]:
    return (STEP_ROWS if scenario.evaluation == "step" else TRACKING_ROWS) + COUNT_ROWS


def as_json(runs: dict[str, HilRun]) -> dict[str, Any]:
    """One object keyed by controller, each with its summary and the paper's figures."""
    out: dict[str, Any] = {}
    for name, run in runs.items():
        entry = run.summary()
        entry["paper"] = {m: v[name] for m, v in PAPER_RESULTS.get(run.scenario.name, {}).items() if name in v}
        out[name] = entry
    return out


def cell(summary: dict[str, Any], metric: str) -> str:
    """One table cell: a figure below one encoder count as "< 1 count", the steady-state
    error of a response that has not settled as "not settled", a runaway as its cycle
    (the JSON keeps the numbers, the resolution and the cause)."""
    v = summary.get(metric)
    if metric == "steady_state_error_mm" and summary.get("settled") is False:
        return NOT_SETTLED
    if metric == "runaway":
        return "-" if v is None else f"{v['controller']} at cycle {v['cycle']}"
    res = summary.get("encoder_resolution_mm")
    if (metric in COUNT_KEYS and isinstance(v, float) and res is not None and res > 0.0
            and abs(v) < res * (1.0 - 1e-6)):   # a whole count read back in mm is not below one
        return BELOW_ONE_COUNT
    return format_figure(v)


def table(runs: dict[str, HilRun], markdown: bool = False) -> str:
    """Metric rows x controller columns, with the paper's value beside ours where it has one."""
    first = next(iter(runs.values()))
    scen = first.scenario.name
    header = ["metric"]
    for name in runs:
        header.append(LABELS.get(name, name))
        header.append("paper")
    lines = []
    for metric in rows_for(first.scenario):
        row = [metric]
        for name, run in runs.items():
            row.append(cell(run.summary(), metric))
            row.append(format_figure(paper_value(scen, metric, name)))
        lines.append(row)
    if markdown:
        out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        out += ["| " + " | ".join(r) + " |" for r in lines]
        return "\n".join(out)
    widths = [max(len(r[i]) for r in [header, *lines]) for i in range(len(header))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(header), fmt(["-" * w for w in widths]), *map(fmt, lines)])


PAIRS = (("pid", "smc-sdob"), ("smc-sob", "smc-sdob"))   # the paper's Fig. 10 and Fig. 11 pairs


def output_names(scenario: str, rate_hz: float, controllers: Sequence[str]) -> list[str]:
    """The files `write_outputs` writes for these runs: all three, the pairs, the report."""
    stem = f"{scenario}-{rate_hz:g}hz"
    pairs = [f"{stem}-{a}-vs-{b}.png" for a, b in PAIRS if a in controllers and b in controllers]
    return [f"{stem}.png", *pairs, f"{stem}.md"]


def write_outputs(runs: dict[str, HilRun], out_dir: str | Path, config: Config) -> list[Path]:
    """PNG figures in the manner of the paper's Figs. 7-11 and a Markdown report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    first = next(iter(runs.values()))
    scen = first.scenario
    names = output_names(scen.name, first.rate_hz, list(runs))
    written = []
    all_png = out / names[0]
    plot_runs(list(runs.values()), all_png, config=config)
    written.append(all_png)
    pairs = [(a, b) for a, b in PAIRS if a in runs and b in runs]
    for (a, b), name in zip(pairs, names[1:-1]):
        p = out / name
        plot_runs([runs[a], runs[b]], p, f"{scen.name}: {LABELS[a]} vs {LABELS[b]} ({first.rate_hz:g} Hz)",
                  config=config)
        written.append(p)
    report = out / names[-1]
    report.write_text(
        f"# {scen.name} at {first.rate_hz:g} Hz\n\n{scen.description}.\n\n"
        f"Config: `{Path(config.source).name}`; scenario: `{Path(scen.source).name}`; "
        f"metrics on the measured (encoder) position.\n\n"
        f"{table(runs, markdown=True)}\n\n"
        + "".join(f"![{p.stem}]({p.name})\n\n" for p in written),
        encoding="utf-8")
    written.append(report)
    return written
