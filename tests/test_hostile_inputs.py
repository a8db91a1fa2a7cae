"""Inputs that cost more than they may, refused before any work: YAML alias bombs and huge
files for check-config, an `extends:` to a FIFO, set-points closer than their moves, a
sparse 1 GiB identify log, currents of 1e308 mA, `--duration-s 1e308`, a Dask timeout of
1e308 s, a plot format matplotlib does not write, a fault injected after the run.

Regression tests of issue 22, rows 6 and 7 (as a config), 10, 12, 13 (`hil --plot x.txt`),
14, 17, 18, 19 and 20. Each input gets one line and exit 2, within a time and a memory that
do not grow with the input (the big ones run under an address-space limit).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIGS, ROOT, hostile, run_cli, run_main, shipped_config, write_recorder_csv
from rtctl.core.schema import MAX_YAML_BYTES

BOMB = "".join(f"{k}: &{k} [{', '.join([f'*{p}'] * 9 if p else ['lol'] * 9)}]\n"
               for p, k in zip([None, *"abcdefgh"], "abcdefghi"))
LIMIT_AS = 1 << 30   # 1 GiB of address space: the old code's 1.45-3.2 GB could not fit


def limited(*args: str, timeout: float = 120.0) -> tuple[subprocess.CompletedProcess, float]:
    """`python -m rtctl ARGS` with its address space limited to LIMIT_AS; (result, seconds)."""
    code = ("import os, resource, sys; resource.setrlimit(resource.RLIMIT_AS, (%d, %d)); "
            "os.execv(sys.executable, [sys.executable, '-m', 'rtctl', *sys.argv[1:]])" % (LIMIT_AS, LIMIT_AS))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)
    return proc, time.monotonic() - t0


def one_line_2(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-1000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-1000:]
    for w in words:
        assert w in lines[0], lines[0]


def test_an_alias_bomb_config_is_refused_at_once(tmp_path):
    """Row 6 as a config: 45 s and 1.45 GB before; refused after composing, under 1 GiB."""
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(f"extends: {CONFIGS / 'testbed.yaml'}\n" + BOMB)
    with hostile("check-config: YAML alias bomb"):
        proc, took = limited("check-config", str(bomb))
        one_line_2(proc, "aliases are expanded")
        print(f"alias bomb config: refused in {took:.2f} s (with the interpreter's start) under {LIMIT_AS >> 20} MiB")


def test_a_config_over_the_size_bound_is_refused_unread(tmp_path):
    """Row 7 as a config: a 1 MiB config took 81 s; refused by its size before it is parsed."""
    big = tmp_path / "big.yaml"
    big.write_text(f"extends: {CONFIGS / 'testbed.yaml'}\n# " + "x" * (1 << 20) + "\n")
    with hostile("check-config: 1 MiB config"):
        proc, took = limited("check-config", str(big))
        one_line_2(proc, f"{MAX_YAML_BYTES}-byte limit")


def test_the_yaml_bound_counts_aliases_once_expanded():
    """MAX_YAML_NODES: a document within it with aliases still loads (anchors are legitimate)."""
    from rtctl.core.schema import MAX_YAML_NODES, _Loader, expanded_size

    import yaml

    node = yaml.compose("a: &x [1, 2, 3]\nb: *x\nc: *x\n", Loader=_Loader)
    assert expanded_size(node, MAX_YAML_NODES) == 1 + 3 + 3 * (1 + 3)   # the map, its keys, [1, 2, 3] thrice
    assert expanded_size(yaml.compose(BOMB, Loader=yaml.SafeLoader), MAX_YAML_NODES) > MAX_YAML_NODES


def test_extends_to_a_fifo_a_device_or_a_directory_is_not_a_regular_file(tmp_path):
    """Row 18."""
    fifo = tmp_path / "base.fifo"
    os.mkfifo(fifo)
    for target in (fifo, Path("/dev/zero"), tmp_path):
        cfg = tmp_path / "c.yaml"
        cfg.write_text(f"extends: {target}\n")
        with hostile("check-config: extends to a FIFO, device, directory"):
            one_line_2(run_main("check-config", str(cfg)), "not a regular file")


def test_set_points_closer_than_their_moves_are_refused_by_check_config(tmp_path):
    """Row 19: the run died of it (exit 1); now check-config refuses it."""
    sc = tmp_path / "sp.yaml"
    sc.write_text("name: sp\nduration_s: 3\ninitial_position_mm: 30\nreference:\n  type: setpoints\n"
                  "  times_s: [0, 1.0, 1.2]\n  positions_mm: [30, 40, 35]\n  transition_s: 0.5\n"
                  "evaluation:\n  kind: tracking\n")
    with hostile("check-config: set-points closer than transition_s"):
        one_line_2(run_main("check-config", str(CONFIGS / "testbed.yaml"), "--scenario", str(sc)),
                   "closer than transition_s")


def test_a_sparse_gigabyte_and_a_line_without_end_are_refused_as_identify_logs(tmp_path):
    """Row 10: 24 s, 3.2 GB and MemoryError before. A file over MAX_LOG_BYTES is refused by its
    size; a smaller one of zeros (no newline) by the line bound, after 64 KiB of reading."""
    huge, zeros = tmp_path / "huge.csv", tmp_path / "zeros.csv"
    for path, size in ((huge, 1 << 30), (zeros, 100 << 20)):
        with open(path, "wb") as f:
            f.truncate(size)   # sparse: no disk used
    for path, words in ((huge, "MiB a log may be"), (zeros, "a line longer than")):
        with hostile("identify: sparse file of zeros"):
            proc, took = limited("identify", str(path))
            one_line_2(proc, words)
            assert took < 30.0, took   # the interpreter's start and the fit's imports; no reading


def test_an_identify_log_with_currents_beyond_the_limit_is_refused(tmp_path):
    """Row 14: rows of u = 1e308 mA were fitted (the flow gain moved, its error x30)."""
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.hil_run import run_hil

    cfg = shipped_config()
    run = run_hil(cfg, load_scenario("identify", cfg.plant.stroke_m), "pid", duration_s=4.0)
    cols = run.recorder.columns
    rows = np.array(run.recorder.rows(), dtype=float)
    rows[100:110, cols.index("u_a")] = 1e305      # 1e308 mA once in the log's mA
    path = tmp_path / "bad.csv"
    write_recorder_csv(path, cols, rows)
    with hostile("identify: currents of 1e308 mA"):
        one_line_2(run_main("identify", str(path)), "beyond the limit")


def test_numbers_too_large_for_a_run_or_a_wait_are_usage_errors(tmp_path):
    """Rows 12 and 17: `run --duration-s 1e308` (OverflowError, exit 1) and `robustness
    --dask-timeout-s 1e308` (waited for ever) are exit 2 before anything starts."""
    for args in (("run", "--duration-s", "1e308", "--socket", str(tmp_path / "s")),
                 ("robustness", "--dask", "tcp://127.0.0.1:1", "--dask-timeout-s", "1e308")):
        with hostile("cli: numbers beyond any run"):
            proc = run_main(*args)
            assert proc.returncode == 2 and "must lie within" in proc.stderr, proc.stderr


def test_a_plot_format_matplotlib_does_not_write_and_a_fault_after_the_run(tmp_path):
    """Rows 13 (`hil --plot x.txt`: ValueError after the run) and 20 (`--inject link-loss@99` on
    a 3 s scenario: exit 0, nothing injected): exit 2 before the run."""
    for args, words in ((("--plot", str(tmp_path / "x.txt")), "not a figure format"),
                        (("--inject", "link-loss@99"), "the run lasts 3 s")):
        with hostile("hil: output format and injection time"):
            proc = run_cli("hil", "--scenario", "step", *args)
            one_line_2(proc, words)
            assert not (tmp_path / "x.txt").exists()


@pytest.mark.parametrize("args", [
    ["identify", "no-such-log.csv", "--model-out", "/proc/rtctl-model.yaml"],
    ["hil", "--scenario", "step", "--controller", "pid", "--plot", "/proc/rtctl-run.png"],
    ["robustness", "--samples", "2", "--write-variant", "0", "/proc/rtctl-variant.yaml"],
])
def test_an_output_in_a_directory_nothing_can_be_created_in_is_refused_before_any_work(args):
    """Issue 22 row 13: as root `os.access` says yes to any directory, so an output was refused
    only after the work (identify after ~17 s). A file is now created and removed there first;
    /proc takes no new file from anyone, root included. (identify's log does not exist: the
    output is judged before it is read.)"""
    p = run_main(*args)
    assert p.returncode == 2 and "is not writable" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
