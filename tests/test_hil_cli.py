"""`rtctl hil` end to end: the PID baseline on the loopback plant, its JSON, log and plot."""

from __future__ import annotations

import json

import numpy as np

from conftest import run_cli
from rtctl.telemetry.records import read_csv

FLOOR_S = 0.0375 / 0.158  # 37.5 mm at the rated no-load speed


def test_pid_step_json_log_and_plot(tmp_path):
    log, plot = tmp_path / "run.csv", tmp_path / "run.png"
    proc = run_cli("hil", "--controller", "pid", "--scenario", "step", "--json",
                   "--log", str(log), "--plot", str(plot))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # exactly one JSON object
    for key in ("controller", "scenario", "rise_time_s", "rise_time_10_90_s", "settling_time_s",
                "overshoot_mm", "steady_state_error_mm", "max_abs_error_mm", "iae_mm_s",
                "max_current_ma", "cycles", "overruns"):
        assert key in out, key
    assert out["controller"] == "pid" and out["scenario"] == "step"
    assert out["rise_time_s"] >= FLOOR_S
    assert np.isfinite(out["steady_state_error_mm"]) and out["steady_state_error_mm"] < 5.0
    assert out["overruns"] == 0 and out["cycles"] == 3000 and out["fault"] is None
    assert out["max_current_ma"] <= 20.0 + 1e-9

    header, rows = read_csv(log)
    assert header[:8] == ["t_s", "x_ref_mm", "v_ref_mm_s", "y_meas_mm", "x_true_mm", "force_n",
                          "u_cmd_ma", "u_ma"]
    # the daemon's log columns (issue 12: one column set for `hil` and `run`), every controller's terms
    assert header[8:15] == ["ctl_id", "state_id", "overruns", "latency_s", "compute_s", "runaway_id",
                            "t_device_s"]
    assert header[15:18] == ["pid_p", "pid_i", "pid_d"] and "d_hat_mm_s3" in header
    assert rows.shape == (3001, len(header))   # every cycle, then the final safe command
    assert np.allclose(np.diff(rows[:, 0]), 1e-3)
    # the loopback device samples once a cycle: its time advances a period a row (the final
    # safe command's row has none)
    assert np.allclose(np.diff(rows[:-1, 14]), 1e-3)
    # the reference ends at the target; the measured position follows within the steady-state error
    assert abs(rows[-1, 1] - 56.25) < 1e-9
    assert abs(rows[-200:, 3].mean() - 56.25) < 5.0
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_rate_and_duration_flags():
    proc = run_cli("hil", "--scenario", "tracking", "--duration-s", "1.5", "--rate-hz", "2000", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["cycles"] == 3000 and out["rate_hz"] == 2000.0 and out["scenario"] == "tracking"


def test_unknown_scenario_one_line():
    proc = run_cli("hil", "--scenario", "no-such-thing")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "unknown scenario 'no-such-thing'" in proc.stderr


def test_duration_before_the_evaluation_window_is_a_usage_error():
    proc = run_cli("hil", "--scenario", "step", "--duration-s", "0.05")
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("rtctl: duration 0.05 s ends before the evaluation of scenario step "
                                   "starts (t = 0.2 s)")
