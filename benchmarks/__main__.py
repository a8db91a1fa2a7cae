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
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
