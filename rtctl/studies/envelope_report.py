"""The envelope study's figures: false trips per rate and controller, and per fault kind the
detection latency and the excursion after detection, as p50/p95/worst beside the nominal rig.

Positions are reported to the encoder's count (0.01 mm on the test bed) and never finer.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from rtctl.core.text import dump_json
from rtctl.studies.envelope_study import EnvelopeStudy, rig_name

__all__ = ["aggregate", "text_table", "write_report"]


def _stats(values: Iterable[float], nominal: float | None) -> dict[str, Any]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return {"p50": None, "p95": None, "worst": None, "nominal": nominal}
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)), "worst": float(v.max()),
            "nominal": nominal}


def _false_trips(study: EnvelopeStudy) -> list[dict[str, Any]]:
    rows = []
    runs = [(t, r) for t, r, k in zip(study.tasks, study.results, study.kinds) if k == "false-trip"]
    for rate in study.rates_hz:
        for ctl in study.controllers:
            mine = [(t, r) for t, r in runs if t.controller == ctl and (t.rate_hz or 0.0) == rate]
            offenders = []
            counts = {"latched": 0, "runaway": 0, "soft_zone": 0, "end_stop": 0}
            for t, r in mine:
                what = [k for k, hit in (("latched", r.get("fault") is not None),
                                         ("runaway", r.get("runaway") is not None),
                                         ("soft_zone", (r.get("soft_zone_cycles") or 0) > 0
                                          or (r.get("soft_limit_contacts") or 0) > 0),
                                         ("end_stop", (r.get("end_stop_hits") or 0) > 0)) if hit]
                for k in what:
                    counts[k] += 1
                if what:
                    offenders.append({"scenario": t.scenario.name, "rig": rig_name(study, t.index),
                                      "variant": t.index, "what": what,
                                      "cause": r.get("fault") or (r.get("runaway") or {}).get("cause")})
            nominal = [r for t, r in mine if t.index < 0]
            rows.append({"rate_hz": rate, "controller": ctl, "runs": len(mine), **counts,
                         "overruns": int(sum(r.get("overruns") or 0 for _, r in mine)),
                         "max_abs_error_mm": _stats((r.get("max_abs_error_mm") for _, r in mine),
                                                    max((r.get("max_abs_error_mm") or 0.0) for r in nominal)
                                                    if nominal else None),
                         "offenders": offenders[:20], "offender_count": len(offenders)})
    return rows


def _faults(study: EnvelopeStudy) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str, str], list[tuple[Any, dict[str, Any]]]] = {}
    for t, r, k in zip(study.tasks, study.results, study.kinds):
        if k == "fault":
            groups.setdefault((t.faults[0].name, t.scenario.name, t.controller), []).append((t, r))
    rows = []
    for (kind, scenario, ctl), every in groups.items():
        mine = [(t, r) for t, r in every if not r["injection"]["early"]]   # rigs that held the scenario
        inj = [r["injection"] for _, r in mine]
        nominal = next((r["injection"] for t, r in mine if t.index < 0), None)
        outcomes: dict[str, int] = {}
        for i in inj:
            outcomes[i["outcome"]] = outcomes.get(i["outcome"], 0) + 1
        missed = [{"rig": rig_name(study, t.index), "outcome": r["injection"]["outcome"],
                   "latency_ms": r["injection"]["latency_ms"], "excursion_mm": r["injection"]["excursion_mm"]}
                  for t, r in mine if not r["injection"]["within_bound"] or r["injection"]["excursion_mm"] > 1.0]
        rows.append({"fault": kind, "scenario": scenario, "controller": ctl, "runs": len(inj),
                     "detected": sum(i["detected"] for i in inj),
                     "within_bound": sum(i["within_bound"] for i in inj),
                     "bound_ms": every[0][1]["injection"]["bound_ms"],
                     "failed_before": len(every) - len(mine),
                     "failed_before_rigs": [rig_name(study, t.index) for t, r in every if r["injection"]["early"]],
                     "outcomes": outcomes,
                     "safe_ms": _stats((i["safe_ms"] for i in inj), nominal and nominal["safe_ms"]),
                     "latency_ms": _stats((i["latency_ms"] for i in inj), nominal and nominal["latency_ms"]),
                     "excursion_mm": _stats((i["excursion_mm"] for i in inj), nominal and nominal["excursion_mm"]),
                     "over_1mm": sum(i["excursion_mm"] > 1.0 for i in inj),
                     "soft_zone": sum(i["soft_zone"] for i in inj), "end_stop": sum(i["end_stop"] for i in inj),
                     "misses": missed[:12]})
    return rows


def aggregate(study: EnvelopeStudy) -> dict[str, Any]:
    """Everything the report prints, JSON-able."""
    return {"config": study.config.source, "samples": study.samples, "seed": study.seed,
            "rigs": study.rigs(), "rates_hz": study.rates_hz, "controllers": study.controllers,
            "fault_samples": study.fault_samples, "runs": len(study.results), "wall_s": study.wall_s,
            "encoder_resolution_mm": study.config.encoder.resolution_m * 1e3,
            "false_trips": _false_trips(study), "faults": _faults(study)}


def _mm(v: float | None, res_mm: float) -> str:
    """A length to the encoder's count, never finer."""
    if v is None:
        return "-"
    digits = max(0, -int(math.floor(math.log10(res_mm)))) if res_mm > 0 else 3
    return f"{v:.{digits}f}"


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}" if v >= 10 else f"{v:.1f}"


def text_table(agg: dict[str, Any]) -> str:
    res = agg["encoder_resolution_mm"]
    lines = [f"false trips: {agg['rigs']} rigs (nominal, {agg['samples']} samples, 3 corners) x "
             f"{len(agg['false_trips']) and 6} envelope scenarios",
             f"{'rate':>6s} {'controller':10s} {'runs':>5s} {'latched':>7s} {'runaway':>7s} {'soft':>5s} "
             f"{'stop':>5s} {'overruns':>8s}  max |e| mm p50/p95/worst (nominal)"]
    for r in agg["false_trips"]:
        e = r["max_abs_error_mm"]
        lines.append(f"{r['rate_hz']:6.0f} {r['controller']:10s} {r['runs']:5d} {r['latched']:7d} {r['runaway']:7d} "
                     f"{r['soft_zone']:5d} {r['end_stop']:5d} {r['overruns']:8d}  {_mm(e['p50'], res)}/"
                     f"{_mm(e['p95'], res)}/{_mm(e['worst'], res)} ({_mm(e['nominal'], res)})")
    lines.append("")
    lines.append(f"fault injection: nominal, {agg['fault_samples']} samples and 3 corners per row; latency from "
                 f"injection to detection; excursion over 10 s from where the device went safe (a latched "
                 f"fault) or from the reference (the fallback in charge); pre: rigs that failed the "
                 f"scenario before the fault (left out)")
    lines.append(f"{'fault':20s} {'scenario':11s} {'controller':10s} {'det':>7s} {'in bnd':>6s} {'bound':>6s} "
                 f"{'latency ms p50/p95/worst':>24s} {'excursion mm p50/p95/worst':>26s} {'>1mm':>4s} "
                 f"{'soft':>4s} {'stop':>4s} {'pre':>3s}")
    for r in agg["faults"]:
        lat, exc = r["latency_ms"], r["excursion_mm"]
        lines.append(f"{r['fault']:20s} {r['scenario']:11s} {r['controller']:10s} {r['detected']:3d}/{r['runs']:<3d} "
                     f"{r['within_bound']:6d} {_ms(r['bound_ms']):>6s} "
                     f"{_ms(lat['p50']) + '/' + _ms(lat['p95']) + '/' + _ms(lat['worst']):>24s} "
                     f"{_mm(exc['p50'], res) + '/' + _mm(exc['p95'], res) + '/' + _mm(exc['worst'], res):>26s} "
                     f"{r['over_1mm']:4d} {r['soft_zone']:4d} {r['end_stop']:4d} {r['failed_before']:3d}")
    return "\n".join(lines)


def write_report(study: EnvelopeStudy, agg: dict[str, Any], out_dir: str, command: str) -> list[Path]:
    """report.md (the tables, the offenders, the command) and envelope.json (agg and every run)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# Envelope study of {agg['config']}", "", f"`{command}`", "",
          f"{agg['runs']} runs in {agg['wall_s']:.1f} s", "", "```", text_table(agg), "```", ""]
    for r in agg["false_trips"]:
        if r["offenders"]:
            md.append(f"## {r['controller']} at {r['rate_hz']:g} Hz: {r['offender_count']} runs with a trip or contact")
            md += [f"- {o['scenario']} on {o['rig']}: {', '.join(o['what'])}: {o['cause'] or ''}" for o in r["offenders"]]
            md.append("")
    for r in agg["faults"]:
        if r["misses"]:
            md.append(f"## {r['fault']} in {r['scenario']}, {r['controller']}: outside the bound or > 1 mm")
            md += [f"- {m['rig']}: {m['outcome']}, latency {_ms(m['latency_ms'])} ms, excursion "
                   f"{_mm(m['excursion_mm'], agg['encoder_resolution_mm'])} mm" for m in r["misses"]]
            md.append("")
    paths = [out / "report.md", out / "envelope.json"]
    paths[0].write_text("\n".join(md))
    runs = [{"kind": k, "scenario": t.scenario.name, "controller": t.controller, "variant": t.index,
             "rate_hz": t.rate_hz, **r} for t, r, k in zip(study.tasks, study.results, study.kinds)]
    paths[1].write_text(dump_json({"aggregate": agg, "runs": runs}))
    json.loads(paths[1].read_text())   # what was written parses
    return paths
