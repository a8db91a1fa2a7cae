"""A scenario read in a process of its own: `python -m rtctl.reference.scenario_worker NAME
STROKE_M MAX_BYTES` (its address space limited to MAX_BYTES) prints the validated scenario as one JSON object, or one error line (exit 2).

The daemon reads a `ctl reference --scenario` file this way (rtctl/daemon/scenario_reader.py):
parsing YAML is pure Python that holds the interpreter lock, so in the daemon's process it
could starve the loop and the control socket; here it runs below the loop's priority, in an
address space of its own bounded by the daemon, and is killed when it runs over time.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict
from typing import Any


def _below_the_loop() -> None:
    """Back to the normal scheduler (a child of a SCHED_FIFO helper inherits it) and niced."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(10)
    except OSError:
        pass


def scenario_json(name: str, stroke_m: float) -> dict[str, Any]:
    """What the daemon needs of a scenario: its name, reference spec and disturbance."""
    from rtctl.reference.scenario import load_scenario

    sc = load_scenario(name, stroke_m)
    return {"name": sc.name, "reference": sc.reference, "disturbance": asdict(sc.disturbance)}


def main(argv: list[str]) -> int:
    _below_the_loop()
    import resource

    limit = int(argv[2])
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    if len(argv) > 3:   # SIGXCPU at the budget, SIGKILL a second later
        cpu = int(argv[3])
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    from rtctl.core.schema import ConfigError

    try:
        out = scenario_json(argv[0], float(argv[1]))
    except (ConfigError, ValueError) as exc:
        print(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, file=sys.stderr)
        return 2
    except MemoryError:
        print("the scenario needs more memory than a scenario may take", file=sys.stderr)
        return 2
    sys.stdout.write(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
