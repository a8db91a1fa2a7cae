"""What a robustness campaign found: per controller and scenario the counts, the spread of
each metric beside its nominal figure, the worst sample; as JSON and tables (the report's
files and figures: rtctl/studies/robustness_output.py).

`METRICS` and `COUNTS` are the one list of the summary keys a campaign aggregates (the keys
of `rtctl hil --json`). A key that no run's summary has is reported as not available
(None / "n/a"), never as 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtctl.studies.metrics import BELOW_ONE_COUNT
from rtctl.studies.plotting import LABELS
from rtctl.studies.robustness import Campaign, iter_runs
from rtctl.core.text import json_ready
from rtctl.studies.uncertainty import describe
from rtctl.core.units import MM


@dataclass(frozen=True, slots=True)
class Metric:
    key: str              # summary key
    label: str
    length: bool          # a position figure in mm: below one encoder count it is not measured


# The aggregated metrics, in table order (a scenario shows those its summaries have).
METRICS: tuple[Metric, ...] = (
    Metric("steady_state_error_mm", "steady-state error (mm)", True),
    Metric("final_rms_error_mm", "final-window RMS error (mm)", True),
    Metric("final_p2p_error_mm", "final-window peak-to-peak error (mm)", True),
    Metric("max_abs_error_mm", "max error (mm)", True),
    Metric("rms_error_mm", "RMS error (mm)", True),
    Metric("iae_mm_s", "IAE (mm s)", False),
    Metric("rise_time_s", "rise time 0-100 % (s)", False),
    Metric("overshoot_mm", "overshoot (mm)", True),
    Metric("sum_abs_du_ma", "sum |du| (mA)", False),
    Metric("current_limit_fraction", "cycles at the current limit (fraction)", False),
)


@dataclass(frozen=True, slots=True)
class Count:
    name: str                         # output key
    key: str                          # summary key
    hit: Callable[[Any], bool]        # does this run count
    label: str


# Per-sample events counted over the set: a run counts once however often it happens in it.
COUNTS: tuple[Count, ...] = (
    Count("runaways", "runaway", lambda v: v is not None, "runaways"),
    Count("soft_limit_contacts", "soft_limit_contacts", lambda v: bool(v), "soft-limit contacts"),
    Count("faults", "fault", lambda v: v is not None, "faults"),
    Count("fallback", "fallback_active", lambda v: bool(v), "on the fallback"),
)
# The worst sample: a runaway or a fault first, then the largest of this key.
WORST_BY = "max_abs_error_mm"
# The metrics drawn against each parameter (those a scenario has): accuracy, limit cycles, effort.
SCATTER = ("max_abs_error_mm", "steady_state_error_mm", "final_rms_error_mm", "iae_mm_s",
           "current_limit_fraction")
PERCENTILES = (50, 95)


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile as a sample value (numpy's "inverted_cdf"): the smallest value that
    at least q % of the samples do not exceed. A missing value (the metric undefined, e.g. the
    step never reached) is +inf."""
    return float(np.percentile(np.asarray(values, dtype=float), q, method="inverted_cdf"))


def metric_value(summary: dict[str, Any], key: str) -> float:
    v = summary.get(key)
    return math.inf if v is None else float(v)


def _count(runs: list[dict[str, Any]], c: Count) -> dict[str, Any] | None:
    if not any(c.key in r for r in runs):
        return None
    hits = [r["variant"] for r in runs if c.hit(r.get(c.key))]
    out: dict[str, Any] = {"samples": len(hits), "first_samples": hits[:10]}
    if c.key == "soft_limit_contacts":
        out["cycles"] = int(sum(r.get(c.key) or 0 for r in runs))
    return out


def _badness(r: dict[str, Any]) -> tuple[int, float]:
    bad = any(c.hit(r.get(c.key)) for c in COUNTS if c.name in ("runaways", "faults"))
    v = metric_value(r, WORST_BY)
    return (1 if bad else 0, v if math.isfinite(v) else math.inf)


def aggregate(c: Campaign) -> dict[str, Any]:
    """The campaign's result as one JSON-able object (numbers in the summaries' units)."""
    resolution_mm = c.config.encoder.resolution_m * (1.0 / MM)   # as the session's summary
    results = []
    for sc, name, runs, nominal in iter_runs(c):
        variants = {v.index: v for v in c.variants[sc.name]}
        entry: dict[str, Any] = {"scenario": sc.name, "controller": name, "samples": len(runs)}
        for cnt in COUNTS:
            entry[cnt.name] = _count(runs, cnt)
        metrics: dict[str, Any] = {}
        for m in METRICS:
            if not any(m.key in r for r in runs):
                continue
            vals = [metric_value(r, m.key) for r in runs]
            row = {"nominal": nominal.get(m.key),
                   **{f"p{q}": percentile(vals, q) for q in PERCENTILES},
                   "max": max(vals), "missing": sum(1 for v in vals if not math.isfinite(v))}
            metrics[m.key] = json_ready(row)
        entry["metrics"] = metrics
        entry["not_available"] = sorted({cnt.key for cnt in COUNTS if entry[cnt.name] is None}
                                        | {m.key for m in METRICS if m.key not in entry["metrics"]
                                           and _expected(m.key, sc.evaluation)})
        worst = max(runs, key=_badness)
        wv = variants[worst["variant"]]
        entry["worst"] = {"sample": wv.index, "by": WORST_BY, "value": worst.get(WORST_BY),
                          "runaway": worst.get("runaway"), "fault": worst.get("fault"),
                          "factors": dict(wv.factors), "values": dict(wv.values)}
        results.append(entry)
    return {"config": c.config.source, "samples": c.samples, "seed": c.seed,
            "scenarios": [sc.name for sc in c.scenarios], "controllers": c.controllers,
            "resolution_mm": resolution_mm, "rate_hz": next(iter(c.nominal.values()))["rate_hz"],
            "uncertainty": describe(c.config.uncertainty), "results": results,
            "wall_s": c.wall_s, "workers": c.workers, "dask": c.dask_address}


# Metrics a scenario's evaluation is meant to have (to name the missing ones as not available).
_STEP_ONLY = {"steady_state_error_mm", "final_rms_error_mm", "final_p2p_error_mm", "rise_time_s", "overshoot_mm"}
_TRACKING_ONLY = {"rms_error_mm"}


def _expected(key: str, evaluation: str) -> bool:
    if evaluation == "step":
        return key not in _TRACKING_ONLY
    return key not in _STEP_ONLY


def fmt(value: float | None, length: bool, resolution_mm: float) -> str:
    """A figure for a table: '< 1 count' below the encoder's resolution for a position."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if length and abs(value) < resolution_mm:
        return BELOW_ONE_COUNT
    return f"{value:.3g}" if abs(value) < 1e4 else f"{value:.3e}"


def _count_cell(v: dict[str, Any] | None) -> str:
    return "n/a" if v is None else str(v["samples"])


def table_rows(agg: dict[str, Any]) -> list[list[str]]:
    """Header and rows: one block per scenario and controller."""
    res = agg["resolution_mm"]
    rows = [["scenario", "controller", "metric", "nominal", "p50", "p95", "max", "worst sample"]]
    for e in agg["results"]:
        label = LABELS.get(e["controller"], e["controller"])
        counts = ", ".join(f"{cnt.label} {_count_cell(e[cnt.name])}" for cnt in COUNTS)
        rows.append([e["scenario"], label, f"{e['samples']} samples: {counts}", "", "", "", "",
                     str(e["worst"]["sample"])])
        for m in METRICS:
            s = e["metrics"].get(m.key)
            if s is None:
                if m.key in e["not_available"]:
                    rows.append(["", "", m.label, "n/a", "n/a", "n/a", "n/a", ""])
                continue
            miss = f" ({s['missing']} undefined)" if s["missing"] else ""
            rows.append(["", "", m.label + miss, fmt(s["nominal"], m.length, res),
                         *(fmt(s[f"p{q}"], m.length, res) for q in PERCENTILES),
                         fmt(s["max"], m.length, res), ""])
    return rows


def text_table(agg: dict[str, Any]) -> str:
    rows = table_rows(agg)
    widths = [max(len(r[i]) for r in rows if not (i == 2 and "samples:" in r[i])) for i in range(len(rows[0]))]
    out = []
    for r in rows:
        if "samples:" in r[2]:
            out.append(f"{r[0]} / {r[1]}: {r[2]}; worst sample {r[7]}")
            continue
        out.append("  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(out)


def markdown_table(agg: dict[str, Any]) -> str:
    rows = table_rows(agg)
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def check_campaign(agg: Any) -> None:
    """ValueError naming the first thing missing unless `agg` has what the tables read of
    `aggregate`'s result (a campaign.json read back)."""
    number = (int, float, type(None))

    def need(obj: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            raise ValueError(f"{where}: no {key!r}")
        if not isinstance(obj[key], kind) or isinstance(obj[key], bool):
            raise ValueError(f"{where}.{key}: not the type a campaign has there")
        return obj[key]

    need(agg, "resolution_mm", (int, float), "campaign")
    need(agg, "samples", int, "campaign")
    need(agg, "controllers", list, "campaign")
    for i, e in enumerate(need(agg, "results", list, "campaign")):
        where = f"campaign.results[{i}]"
        for key, kind in (("scenario", str), ("controller", str), ("samples", int), ("metrics", dict),
                          ("not_available", list), ("worst", dict)):
            need(e, key, kind, where)
        need(e["worst"], "sample", int, f"{where}.worst")
        for cnt in COUNTS:
            if need(e, cnt.name, (dict, type(None)), where) is not None:
                need(e[cnt.name], "samples", int, f"{where}.{cnt.name}")
        for key in e["metrics"]:
            for q in ("nominal", *(f"p{q}" for q in PERCENTILES), "max"):
                need(e["metrics"][key], q, number, f"{where}.metrics.{key}")
            need(e["metrics"][key], "missing", int, f"{where}.metrics.{key}")


# The README's over-the-set results: (scenario, metric) rows, in order.
HEADLINE: tuple[tuple[str, str], ...] = (
    ("step", "final_rms_error_mm"), ("step", "steady_state_error_mm"), ("step", "max_abs_error_mm"),
    ("step-raw", "final_rms_error_mm"), ("step-raw", "steady_state_error_mm"), ("step-raw", "rise_time_s"),
    ("tracking", "max_abs_error_mm"), ("disturbance-step", "iae_mm_s"),
)


def headline_table(agg: dict[str, Any]) -> str:
    """Markdown rows of HEADLINE for each controller: nominal, p50, p95, worst, the samples
    with a runaway / soft-limit contact, and the paper's test-bed figure (its step was unshaped)."""
    from rtctl.studies.paper import paper_value

    res = agg["resolution_mm"]
    n = agg["samples"]
    by = {(e["scenario"], e["controller"]): e for e in agg["results"]}
    lines = [f"| experiment | metric | controller | nominal | p50 | p95 | worst | runaways / soft-limit "
             f"contacts (of {n}) | paper |", "|---|---|---|---|---|---|---|---|---|"]
    metric = {m.key: m for m in METRICS}
    for scen, key in HEADLINE:
        for name in agg["controllers"]:
            e = by.get((scen, name))
            if e is None:
                continue
            m = metric[key]
            s = e["metrics"].get(key)
            cells = ["n/a"] * 4 if s is None else [fmt(s["nominal"], m.length, res), fmt(s["p50"], m.length, res),
                                                   fmt(s["p95"], m.length, res), fmt(s["max"], m.length, res)]
            events = " / ".join(_count_cell(e[c]) for c in ("runaways", "soft_limit_contacts"))
            paper = paper_value("step" if scen == "step-raw" else scen, key, name)
            lines.append(f"| {scen} | {m.label} | {LABELS.get(name, name)} | " + " | ".join(cells)
                         + f" | {events} | {'-' if paper is None else f'{paper:g}'} |")
    return "\n".join(lines)
