"""The paper's reported results (Section 5), the figures our runs are set beside."""

from __future__ import annotations

# scenario -> metric key (as in metrics.report) -> controller -> value. Absent: not reported.
PAPER_RESULTS: dict[str, dict[str, dict[str, float]]] = {
    "tracking": {  # experiment 1, Figs. 7-9
        "max_abs_error_mm": {"pid": 14.5, "smc-sdob": 9.5},
    },
    "step": {      # experiments 2/3, Figs. 10-11: 37.5 mm step
        "rise_time_s": {"pid": 1.32, "smc-sob": 1.25, "smc-sdob": 1.15},
        "steady_state_error_mm": {"pid": 1.28, "smc-sob": 0.58, "smc-sdob": 0.32},
    },
}

# The paper's step (experiments 2/3) was run unshaped on its test bed: its figures stand beside
# both our shaped `step` and the raw `step-raw`.
PAPER_RESULTS["step-raw"] = PAPER_RESULTS["step"]


def paper_value(scenario: str, metric: str, controller: str) -> float | None:
    return PAPER_RESULTS.get(scenario, {}).get(metric, {}).get(controller)
