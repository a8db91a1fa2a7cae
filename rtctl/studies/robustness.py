"""The robustness campaign: every controller on many drawn rigs of the uncertainty set.

A campaign is a list of `Task`s (config, scenario, controller, variant), each one HIL run
(`rtctl.studies.hil_run.run_hil`) on the plant of its variant with the controllers' nominal model.
Tasks run in this process (`workers=1`), on a local process pool or on a Dask distributed
scheduler; every task is self-contained (the config travels as its parsed YAML, the variant
as its values), so its result depends on nothing but the task, and results are gathered
in task order: the same seed gives bit-identical results on any of the three.
The aggregation and the report are in `rtctl.studies.robustness_report`.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from rtctl.config import Config, parse_config
from rtctl.hil.plant.faults import FaultSpec
from rtctl.reference.scenario import Scenario
from rtctl.core.schema import ConfigError
from rtctl.studies.uncertainty import Variant, apply_variant, latin_hypercube, nominal_variant

__all__ = ["Task", "Campaign", "CampaignError", "plain", "make_tasks", "run_task", "run_tasks",
           "run_campaign", "select_variant", "default_workers"]

NOMINAL = -1   # the index of the nominal variant (uncertainty.nominal_variant)


class CampaignError(Exception):
    """The cluster could not be used (unreachable scheduler, `distributed` missing)."""


def plain(obj: Any) -> Any:
    """A deep copy made of dicts, lists and scalars (mapping proxies and tuples unwrapped)."""
    if isinstance(obj, Mapping):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    return obj


@dataclass(frozen=True, slots=True)
class Task:
    """One HIL run of a campaign. Picklable: the config is its parsed YAML mapping (the
    parsed Config holds mapping proxies), the variant its index and values."""

    config_source: str
    config_data: Mapping[str, Any]
    config_key: str                       # digest of config_data: the workers' parse cache
    scenario: Scenario
    controller: str
    index: int                            # the variant's index; NOMINAL for the documented plant
    values: tuple[tuple[str, float], ...]
    rate_hz: float | None = None
    duration_s: float | None = None
    faults: tuple[FaultSpec, ...] = ()    # injected (rtctl.studies.envelope_faults judges them)

    def variant(self) -> Variant:
        return Variant(self.index, MappingProxyType(dict(self.values)), MappingProxyType({}))


_CONFIGS: dict[str, Config] = {}   # per worker process: config_key -> parsed Config


def _config(task: Task) -> Config:
    cfg = _CONFIGS.get(task.config_key)
    if cfg is None:
        cfg = parse_config(task.config_data, task.config_source)
        _CONFIGS.clear()              # one campaign at a time: keep one
        _CONFIGS[task.config_key] = cfg
    return cfg


def run_task(task: Task) -> dict[str, Any]:
    """The summary (`rtctl hil --json`) of one task's run, with the variant's index."""
    from rtctl.studies.hil_run import run_hil

    config, scenario = apply_variant(_config(task), task.scenario, task.variant())
    run = run_hil(config, scenario, task.controller, rate_hz=task.rate_hz, duration_s=task.duration_s,
                  faults=task.faults)
    out = run.summary()
    out["variant"] = task.index
    out["soft_zone_cycles"] = soft_zone_cycles(config, run)
    if task.faults:
        from rtctl.studies.envelope_faults import injection_outcome
        out["injection"] = injection_outcome(config, run, task.faults[0])
    return out


def soft_zone_cycles(config: Config, run: Any) -> int:
    """Samples of the true position inside a soft-stroke zone (or beyond it): the nozzle near an end stop."""
    import numpy as np

    x = np.asarray(run.recorder.column("x_true_m"))
    s = config.safety
    return int(np.count_nonzero((x < s.soft_stroke_min_m) | (x > s.soft_stroke_max_m)))


def run_batch(tasks: Sequence[Task]) -> list[dict[str, Any]]:
    """Several tasks in one call to a worker: the hand-out, the pickling of the config the tasks
    share (pickled once per batch) and the result's return are paid per batch, not per run."""
    return [run_task(t) for t in tasks]


def batches(n_tasks: int, workers: int) -> list[range]:
    """Consecutive index ranges: BATCHES_PER_WORKER per worker, so that a worker that finishes
    early still finds work (a campaign mixes fast and slow runs), each as large as that allows."""
    size = max(1, math.ceil(n_tasks / (max(1, workers) * BATCHES_PER_WORKER)))
    return [range(a, min(a + size, n_tasks)) for a in range(0, n_tasks, size)]


def config_payload(config: Config) -> tuple[dict[str, Any], str]:
    """The config as a plain mapping the workers re-parse, and its digest."""
    data = plain(config.raw)
    key = hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()[:16]
    return data, key


def make_tasks(config: Config, scenario: Scenario, controllers: Sequence[str],
               variants: Sequence[Variant], *, rate_hz: float | None = None,
               duration_s: float | None = None, faults: tuple[FaultSpec, ...] = ()) -> list[Task]:
    """One task per controller and variant (controller-major, variants in their order)."""
    data, key = config_payload(config)
    return [Task(config.source, data, key, scenario, name, v.index,
                 tuple((k, float(x)) for k, x in v.values.items()), rate_hz, duration_s, faults)
            for name in controllers for v in variants]


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # not on Linux
        return max(1, os.cpu_count() or 1)


Progress = Callable[[int], None]
# Batches handed to each worker: 4 keeps two workers within a quarter of a batch of each
# other at the end of a campaign while a batch of a 600-run campaign still holds ~75 runs.
BATCHES_PER_WORKER = 4


def process_pool(workers: int) -> concurrent.futures.ProcessPoolExecutor:
    """A pool of `workers` processes, started the fastest safe way."""
    import multiprocessing

    # fork starts a worker at once with everything imported; with other threads running
    # (a fork would copy their locks mid-use) each worker starts a clean interpreter instead
    methods = multiprocessing.get_all_start_methods()
    method = "fork" if "fork" in methods and threading.active_count() == 1 else (
        "forkserver" if "forkserver" in methods else "spawn")
    return concurrent.futures.ProcessPoolExecutor(max_workers=workers,
                                                  mp_context=multiprocessing.get_context(method))


def run_tasks(tasks: Sequence[Task], *, workers: int = 1, dask_address: str | None = None,
              dask_timeout_s: float = 5.0, progress: Progress | None = None) -> list[dict[str, Any]]:
    """Every task's summary, in task order. `progress(k)` is called as the k-th result arrives."""
    if dask_address is not None:
        return _run_dask(tasks, dask_address, dask_timeout_s, progress)
    results: list[dict[str, Any] | None] = [None] * len(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for i, t in enumerate(tasks):
            results[i] = run_task(t)
            if progress:
                progress(i + 1)
        return results  # type: ignore[return-value]
    cf = concurrent.futures
    parts = batches(len(tasks), workers)
    warm_kernels(tasks[0])
    with process_pool(workers) as ex:
        futures = {ex.submit(run_batch, [tasks[i] for i in part]): part for part in parts}
        done = 0
        for fut in cf.as_completed(futures):
            part = futures[fut]
            for i, res in zip(part, fut.result()):
                results[i] = res
            done += len(part)
            if progress:
                progress(done)
    return results  # type: ignore[return-value]


def warm_kernels(task: Task) -> None:
    """Load the compiled kernels (the plant's and every controller's) in this process before the
    pool forks, so that no worker loads them again (about 0.5 s each from the disk cache)."""
    from rtctl.controllers import make_controller
    from rtctl.hil.plant.hydraulics import Plant

    config = _config(task)
    Plant(config.plant, 0.5 * config.plant.stroke_m)
    for name in config.controllers:
        make_controller(name, config.controllers, config.model, config.loop.period_s,
                        config.limits.current_limit_a)


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise CampaignError("--dask needs the 'distributed' package: pip install 'rtctl[dask]'") from None
    return distributed


def _run_dask(tasks: Sequence[Task], address: str, timeout_s: float,
              progress: Progress | None) -> list[dict[str, Any]]:
    distributed = _import_distributed()
    try:
        client = distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise CampaignError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                            f"({type(exc).__name__})") from None
    try:
        # pure=False: two equal tasks are still two runs (the key is not a content hash)
        parts = batches(len(tasks), max(1, sum(client.nthreads().values())))
        futures = client.map(run_batch, [[tasks[i] for i in part] for part in parts], pure=False)
        if progress:
            done = 0
            for fut in distributed.as_completed(futures):
                done += len(parts[futures.index(fut)])
                progress(done)
        return [res for batch in client.gather(futures) for res in batch]
    finally:
        client.close()


@dataclass
class Campaign:
    """A finished campaign: its variants and every run's summary, per scenario."""

    config: Config
    scenarios: list[Scenario]
    controllers: list[str]
    samples: int
    seed: int
    variants: dict[str, list[Variant]]                 # scenario name -> the drawn variants
    runs: dict[tuple[str, str], list[dict[str, Any]]]  # (scenario, controller) -> summaries in variant order
    nominal: dict[tuple[str, str], dict[str, Any]]      # (scenario, controller) -> the nominal run
    wall_s: float = 0.0
    workers: int = 1
    dask_address: str | None = None


def run_campaign(config: Config, scenarios: Sequence[Scenario], controllers: Sequence[str],
                 samples: int, seed: int, *, workers: int = 1, dask_address: str | None = None,
                 dask_timeout_s: float = 5.0, rate_hz: float | None = None,
                 duration_s: float | None = None, progress: Progress | None = None) -> Campaign:
    """Draw `samples` variants (Latin hypercube, `seed`) and run each controller on each, plus
    the nominal plant, for every scenario."""
    for name in controllers:
        if name not in config.controllers:
            raise ConfigError(f"{config.source}: controllers: no section for {name!r}")
    variants = {sc.name: latin_hypercube(config, sc, samples, seed) for sc in scenarios}
    tasks: list[Task] = []
    for sc in scenarios:
        tasks += make_tasks(config, sc, controllers, [nominal_variant(config), *variants[sc.name]],
                            rate_hz=rate_hz, duration_s=duration_s)
    start = time.perf_counter()
    results = run_tasks(tasks, workers=workers, dask_address=dask_address,
                        dask_timeout_s=dask_timeout_s, progress=progress)
    wall = time.perf_counter() - start
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    nominal: dict[tuple[str, str], dict[str, Any]] = {}
    for task, res in zip(tasks, results):
        key = (task.scenario.name, task.controller)
        if task.index == NOMINAL:
            nominal[key] = res
        else:
            runs.setdefault(key, []).append(res)
    return Campaign(config, list(scenarios), list(controllers), samples, seed, variants, runs,
                    nominal, wall, workers, dask_address)


def select_variant(config: Config, scenario: Scenario, spec: str, samples: int, seed: int) -> Variant:
    """Sample `spec` (an index 0..samples-1) of the campaign with `samples` and `seed`, or
    the nominal plant for "nominal"."""
    if spec == "nominal":
        return nominal_variant(config)
    try:
        k = int(spec)
    except ValueError:
        raise ConfigError(f"--variant: must be a sample index or 'nominal', got {spec!r}") from None
    if not 0 <= k < samples:
        raise ConfigError(f"--variant: sample {k} is not in this campaign (0..{samples - 1} with "
                          f"--samples {samples})")
    return latin_hypercube(config, scenario, samples, seed)[k]


class ProgressBar:
    """A one-line progress bar on stderr (redrawn at most every 0.2 s; a line per 10 % when
    stderr is not a terminal). Own code rather than tqdm: a dozen lines, no dependency."""

    def __init__(self, total: int, label: str = "runs", stream=None) -> None:
        self.total = max(1, total)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.start = time.perf_counter()
        self._last_draw = 0.0
        self._last_decile = -1

    def __call__(self, done: int) -> None:
        now = time.perf_counter()
        elapsed = now - self.start
        frac = done / self.total
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        text = f"{self.label} {done}/{self.total} {100 * frac:3.0f}% {elapsed:6.1f} s, ~{eta:.0f} s left"
        if self.tty:
            if done == self.total or now - self._last_draw >= 0.2:
                bar = "#" * int(30 * frac)
                self.stream.write(f"\r[{bar:<30s}] {text}")
                if done == self.total:
                    self.stream.write("\n")
                self.stream.flush()
                self._last_draw = now
        else:
            decile = int(10 * frac)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(text + "\n")
                self.stream.flush()


def iter_runs(c: Campaign) -> Iterator[tuple[Scenario, str, list[dict[str, Any]], dict[str, Any]]]:
    """(scenario, controller, the runs in variant order, the nominal run) of a campaign."""
    for sc in c.scenarios:
        for name in c.controllers:
            yield sc, name, c.runs[(sc.name, name)], c.nominal[(sc.name, name)]
