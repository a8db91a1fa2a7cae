"""A `ctl reference --scenario` file read off the loop's path: in a child process
(rtctl.reference.scenario_worker) with bounded time and memory, waited for in a thread of its
own so that the control socket goes on serving `status` and `stop` meanwhile."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

from rtctl.core.params import DisturbanceParams

READ_CPU_S = 10
"""The CPU a scenario's reading may cost (RLIMIT_CPU): an interpreter's start (~0.3 s) and the
largest YAML file accepted (MAX_YAML_BYTES, ~2 s at the parser's measured 110-150 kB/s), four
times over; past it the child is killed and the request refused."""
READ_TIMEOUT_S = 120.0
"""The wall-clock bound behind it. The child runs at nice 10, whose scheduler weight (110
against 1024) gives it ~10 % of a core another process keeps busy: the CPU bound's 10 s take up
to ~100 s of a loaded host's time. The request waits in a thread of its own meanwhile; status
and stop are served throughout."""
READ_MEMORY_BYTES = 1 << 30
"""The child's address space (RLIMIT_AS): the interpreter with numpy takes ~400 MB of it
(OpenBLAS held to one thread); a scenario within the YAML bounds builds a few MB more."""


class ScenarioReadError(Exception):
    """The scenario was refused; the message is one line."""


def read_scenario(name: str, stroke_m: float) -> tuple[str, dict[str, Any], DisturbanceParams]:
    """(name, reference spec, disturbance) of scenario `name`; ScenarioReadError (one line)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    # the child sets its own address-space limit first (no preexec_fn in a threaded process)
    cmd = [sys.executable, "-m", "rtctl.reference.scenario_worker", name, repr(stroke_m), str(READ_MEMORY_BYTES),
           str(READ_CPU_S)]
    try:
        proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=READ_TIMEOUT_S,
                              env=env)
    except subprocess.TimeoutExpired:
        raise ScenarioReadError(f"reading the scenario took more than {READ_TIMEOUT_S:g} s; refused") from None
    if proc.returncode != 0:
        lines = proc.stderr.decode("utf-8", "replace").strip().splitlines()
        why = lines[-1] if lines and proc.returncode == 2 else f"the reader failed (exit {proc.returncode})"
        if proc.returncode in (-signal.SIGXCPU, -signal.SIGKILL):
            why = f"reading the scenario needed more than {READ_CPU_S} s of CPU; refused"
        elif proc.returncode < 0 or "MemoryError" in why:
            why = f"reading the scenario needed more than {READ_MEMORY_BYTES >> 20} MiB; refused"
        raise ScenarioReadError(why)
    out = json.loads(proc.stdout)
    return out["name"], out["reference"], DisturbanceParams(**out["disturbance"])


class ScenarioReader:
    """One scenario read at a time, in its own thread; `submit` returns its Future."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rtctl-scenario")
        self._busy: Future | None = None

    def submit(self, work: Callable[[], dict[str, Any]]) -> Future | None:
        """`work` in the reader's thread; None while another is still running."""
        if self._busy is not None and not self._busy.done():
            return None
        self._busy = self._pool.submit(work)
        return self._busy

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
