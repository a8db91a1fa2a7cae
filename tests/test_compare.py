"""`rtctl compare`: the paper's experiments in one command, and the paper's ordering on our plant."""

from __future__ import annotations

import json

from conftest import run_cli


def _compare(*args: str) -> dict:
    proc = run_cli("compare", *args, "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_step_ordering_targets_and_outputs(tmp_path):
    out = _compare("--scenario", "step", "--out", str(tmp_path))
    assert set(out) == {"pid", "smc-sob", "smc-sdob"}
    pid, sob, sdob = out["pid"], out["smc-sob"], out["smc-sdob"]
    for r in out.values():
        assert r["fault"] is None and r["overruns"] == 0 and r["end_stop_hits"] == 0
    assert pid["paper"] == {"rise_time_s": 1.32, "steady_state_error_mm": 1.28}
    # the paper's ordering
    assert sdob["rise_time_s"] < pid["rise_time_s"]
    assert sdob["steady_state_error_mm"] < pid["steady_state_error_mm"]
    assert sdob["max_abs_error_mm"] < pid["max_abs_error_mm"]
    assert sdob["steady_state_error_mm"] < sob["steady_state_error_mm"]
    # the targets on the documented plant (the paper had 1.15 s and 0.32 mm)
    assert sdob["rise_time_s"] <= 0.6 and sdob["steady_state_error_mm"] <= 0.02
    assert sdob["rise_time_s"] >= 0.0375 / 0.158  # never faster than the valve allows
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["step-1000hz-pid-vs-smc-sdob.png", "step-1000hz-smc-sob-vs-smc-sdob.png",
                     "step-1000hz.md", "step-1000hz.png"]
    report = (tmp_path / "step-1000hz.md").read_text()
    assert "| rise_time_s |" in report and "1.32" in report and "![step-1000hz](step-1000hz.png)" in report


def test_tracking_target_and_ordering():
    out = _compare("--scenario", "tracking")
    assert out["smc-sdob"]["max_abs_error_mm"] <= 1.0
    assert out["smc-sdob"]["max_abs_error_mm"] < out["pid"]["max_abs_error_mm"]
    assert out["smc-sdob"]["paper"] == {"max_abs_error_mm": 9.5}
    assert all(r["end_stop_hits"] == 0 and r["fault"] is None for r in out.values())


def test_disturbance_step_isolates_the_dob():
    out = _compare("--scenario", "disturbance-step")
    iae = {k: v["iae_mm_s"] for k, v in out.items()}
    assert iae["smc-sdob"] < iae["smc-sob"] < iae["pid"]


def test_table_beside_the_paper_and_rate():
    proc = run_cli("compare", "--scenario", "step", "--rate-hz", "2000", timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("step at 2000 Hz")
    header = lines[1].split()
    assert header == ["metric", "PID", "paper", "SMC", "S-Ob", "paper", "SMC", "S/D-Ob", "paper"]
    rise = next(line for line in lines if line.startswith("rise_time_s")).split()
    assert rise[2] == "1.32" and rise[4] == "1.25" and rise[6] == "1.15"


def test_raw_step_table_shows_the_reference_rise_and_what_has_not_settled():
    """The paper's unshaped 37.5 mm step: the reference rises at once (its rise time is 0), no
    controller faults or trips, and the PID, still decaying at 3 s, shows "not settled"
    instead of a steady-state error (the JSON keeps the number and the flag)."""
    proc = run_cli("compare", "--scenario", "step-raw", timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()[3:]}
    assert rows["reference_rise_time_s"][0] == "0"
    assert " ".join(rows["steady_state_error_mm"]).startswith("not settled")
    out = _compare("--scenario", "step-raw")
    for r in out.values():
        assert r["fault"] is None and r["runaway"] is None and r["soft_limit_contacts"] == 0
        assert r["reference_rise_time_s"] == 0.0 and r["encoder_resolution_mm"] == 0.01
    assert out["pid"]["settled"] is False and out["pid"]["steady_state_error_mm"] > 1.0
    assert out["smc-sdob"]["settled"] is True
    assert out["pid"]["paper"] == {"rise_time_s": 1.32, "steady_state_error_mm": 1.28}   # the paper ran it raw
