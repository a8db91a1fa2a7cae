"""A robustness campaign on a Dask LocalCluster, in a process of its own; the campaign's runs
and nominal results pickled to a file.

`python tests/dask_campaign.py CONFIG SCENARIO CONTROLLERS SAMPLES SEED OUT.pkl`. Run by
tests/test_robustness.py in a subprocess because a Dask client leaves its event-loop and
offload threads in the process for good: in the test session they woke up and took the
interpreter lock from the real-time tests that ran later (a transport-step loop missed 15 %
of its deadlines, its other threads 'IO loop' and 'Dask-Offload_0')."""

from __future__ import annotations

import pickle
import sys


def main(argv: list[str]) -> int:
    import distributed

    from rtctl.config import load_config
    from rtctl.studies.robustness import run_campaign
    from rtctl.reference.scenario import load_scenario

    config, scenario, controllers, samples, seed, out = argv
    cfg = load_config(config)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_campaign(cfg, [load_scenario(scenario)], tuple(controllers.split(",")), int(samples),
                           int(seed), dask_address=cluster.scheduler_address)
    with open(out, "wb") as f:
        pickle.dump({"runs": res.runs, "nominal": res.nominal}, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
