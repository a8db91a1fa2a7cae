"""`scripts/bench`: every performance figure of the project, measured in one run.

Each section reports medians over repeats and ratios against a baseline measured in the
same run. Usage: python -m benchmarks [SECTION ...] [--json FILE]; sections: see SECTIONS.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from typing import Any

from rtctl.core.text import first_line

# section -> (module, function); each function returns a JSON-able dict.
SECTIONS: dict[str, tuple[str, str]] = {
    "hil": ("benchmarks.hil", "bench_hil"),
    "cycle": ("benchmarks.cycle", "bench_cycle"),
    "controllers": ("benchmarks.controllers", "bench_controllers"),
    "transport": ("benchmarks.transport", "bench_transports"),
    "codecs": ("benchmarks.codecs", "bench_codecs"),
    "latency": ("benchmarks.latency", "bench_latency"),
    "identify": ("benchmarks.identify", "bench_identify"),
    "robustness": ("benchmarks.robustness", "bench_robustness"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench", description=first_line(__doc__))
    parser.add_argument("sections", nargs="*", choices=[*SECTIONS, []], help="default: all")
    parser.add_argument("--json", metavar="FILE", help="also write all results to FILE")
    args = parser.parse_args(argv)
    results: dict[str, Any] = {}
    for name in args.sections or list(SECTIONS):
        module, func = SECTIONS[name]
        print(f"== {name}", flush=True)
        start = time.perf_counter()
        results[name] = getattr(importlib.import_module(module), func)()
        print(json.dumps(results[name], indent=2, default=str), flush=True)
        print(f"   ({time.perf_counter() - start:.1f} s)", flush=True)
    print(summary(results), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2, default=str)
    return 0


def _get(results: dict[str, Any], *path: str) -> Any:
    node: Any = results
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _fmt(value: Any, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.{digits}g}{unit}"


# The speed figures the project is judged by: (what, section, path to the figure, unit, target).
FIGURES: tuple[tuple[str, str, tuple[str, ...], str, str], ...] = (
    ("plant alone, simulated s per wall s", "hil", ("plant_alone_sim_s_per_wall_s",), "", "-"),
    ("rtctl hil, S/D-Ob, simulated s per wall s", "hil", ("smc-sdob", "sim_s_per_wall_s"), "", ">= 100"),
    ("  ratio to the plant alone", "hil", ("smc-sdob", "ratio_to_plant_alone"), "", "-"),
    ("one simulated S/D-Ob cycle", "cycle", ("cycle_us",), " us", "<= 10 us"),
    ("  of it the loop's own Python between the timed parts", "cycle", ("loop_own_rest_us",), " us", "-"),
    ("campaign (200 x 3 step runs + nominal), all cores, wall", "robustness", ("parallel_wall_s",), " s", "<= 15 s"),
    ("  the same, serially", "robustness", ("serial_wall_s",), " s", "-"),
    ("  identical results", "robustness", ("identical_results",), "", "yes"),
    ("rtctl identify fit of the 24 s log", "identify", ("fit_wall_s",), " s", "<= 3 s"),
    ("PID update, median", "controllers", ("pid_median_us",), " us", "-"),
    ("S-Ob update, median", "controllers", ("smc_sob_median_us",), " us", "-"),
    ("S/D-Ob update, median", "controllers", ("smc_sdob_median_us",), " us", "-"),
    ("simple-pid update, median (the baseline)", "controllers", ("simple_pid_median_us",), " us", "-"),
    ("  S/D-Ob / simple-pid", "controllers", ("smc_sdob_vs_simple_pid",), "", "<= 2"),
    ("daemon cycle compute, median", "latency", ("rtctl", "compute_us", "p50"), " us", "<= 50 us"),
    ("daemon cycle compute, p99", "latency", ("rtctl", "compute_us", "p99"), " us", "<= 150 us"),
)


def summary(results: dict[str, Any]) -> str:
    """The figures of FIGURES that this run measured, each beside its target."""
    rows = [(what, _fmt(_get(results, section, *path), unit), target)
            for what, section, path, unit, target in FIGURES if section in results]
    if not rows:
        return ""
    width = max(len(r[0]) for r in rows)
    lines = ["== summary", f"{'figure'.ljust(width)}  {'measured':>10}  target"]
    lines += [f"{w.ljust(width)}  {m:>10}  {t}" for w, m, t in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
