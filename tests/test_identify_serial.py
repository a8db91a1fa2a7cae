"""Identification from a log recorded in real time over the serial link to the virtual DSP.

The daemon (`rtctl run`, serial driver) drives the virtual DSP's plant; `rtctl ctl reference
--scenario identify` plays the excitation; `rtctl identify` fits that log. The same plant
identified from a lockstep loopback run must give the same flow gain, null bias and spool
time constant within what identification promises (IDENTIFICATION_TOLERANCE: the README's
targets, which cover model error: a fit's standard error covers the noise only, and the serial
log's link timing is a model error the lockstep log does not have). The transport
delay differs between the two (the link adds up to a period or two) and is not compared.
Only the daemon's cycles in the running state enter the fit; the periods an overrun
skipped are put back with the current held, and late reads are not compared, so the
daemon's overruns do not spoil it. Nor do the virtual DSP's stalls: the log's device time
shows them, and a stall of more than one read breaks the log there. Its short late wake-ups
still do (see DSP_LATE_SHARE_MAX): a host that starves it is reported as a skip with the
figures. The daemon and the virtual DSP run SCHED_FIFO where allowed, as on the rig.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import CONFIGS, ROOT, run_cli, write_recorder_csv
from rtctl.config import load_config
from rtctl.reference.scenario import load_scenario
from rtctl.studies.hil_run import run_hil
from rtctl.telemetry.records import read_csv
from support.daemon import ctl, wait_up
from support.dsp import DspProcess

# What identification promises (README, "How well it does"), as (kind, bound): the flow gain
# within 3 %, the null bias within 0.05 mA, the spool time constant within 20 % (it trades
# against a period of delay, and the link adds one).
IDENTIFICATION_TOLERANCE = {"rated_flow_l_min": ("rel", 0.03), "valve_null_bias_ma": ("abs", 0.05),
                            "spool_time_constant_ms": ("rel", 0.20)}
COMPARED = tuple(IDENTIFICATION_TOLERANCE)
# A virtual DSP that wakes late integrates the plant over the missed periods with the newest
# current (a real DSP is not starved so). A stall of several periods shows in the log's device
# time and breaks the log there; a wake-up one period late shows as one read without a new
# sample, which is not compared, but the command it applied a period early is not seen, and
# the fit takes it for the plant. Measured here: late wake-ups in 10 % and 18 % of its periods
# moved the flow gain by -2.4 % and +3.0 % (an error about proportional to the share), so
# above 2 % the test's 3 % bound judges the host rather than the identification.
DSP_LATE_SHARE_MAX = 0.02


def _config(tmp: Path) -> Path:
    """serial-dsp.yaml, the loop SCHED_FIFO (granted to root; else a warning and on), with the
    overrun-burst, stale-feedback and heartbeat trips raised: a shared 2-core machine stalls a
    Python process for tens of ms now and then, which is not what this test is about (the fit leaves out the stretched periods; the trips have their
    own tests)."""
    path = tmp / "serial.yaml"
    path.write_text(yaml.safe_dump({"extends": str(CONFIGS / "serial-dsp.yaml"),
                                    "daemon": {"sched_fifo_priority": 50},
                                    "envelope": {"host_stall_ms": 1000.0},
                                    "safety": {"heartbeat_timeout_ms": 5000.0}}))
    return path


def test_identification_over_serial_matches_loopback(tmp_path):
    cfg_path = _config(tmp_path)
    cfg = load_config(cfg_path)
    sc = load_scenario("identify", cfg.plant.stroke_m)
    sock, log = tmp_path / "ctl.sock", tmp_path / "serial.csv"
    with DspProcess("--config", str(cfg_path), "--transport", "serial", "--port", "pty",
                    "--initial-position-mm", "37.5", "--watchdog-ms", "500") as dsp:
        with open(tmp_path / "daemon.err", "w") as err:
            proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(cfg_path),
                                     "--port", dsp.port, "--socket", str(sock), "--log", str(log)],
                                    cwd=ROOT, stderr=err, stdout=subprocess.DEVNULL)
        try:
            wait_up(sock, proc)
            reply = ctl(sock, "reference", "--scenario", "identify")
            time.sleep(reply["move_s"] + sc.duration_s + 0.5)
            proc.send_signal(signal.SIGTERM)
            # 4: a fault latched (a starved process on a loaded machine); the rows before it count
            assert proc.wait(timeout=30) in (0, 4), (tmp_path / "daemon.err").read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        dsp_exit = next(e for e in reversed(dsp.all_events()) if e.get("event") == "exit")
    header, rows = read_csv(log)
    cycles, overruns = len(rows), rows[-1, header.index("overruns")]
    load = (f"(the daemon missed {overruns:.0f} of {cycles + overruns:.0f} periods; the virtual DSP woke late "
            f"{dsp_exit['overruns']} times in {dsp_exit['plant_periods']} periods)")
    late_share = int(dsp_exit["overruns"]) / max(int(dsp_exit["plant_periods"]), 1)
    if late_share > DSP_LATE_SHARE_MAX:
        pytest.skip(f"the host starved the virtual DSP, the run is not a rig's: {load}")
    serial = run_cli("identify", str(log), "--config", str(cfg_path), "--json", timeout=600)
    assert serial.returncode == 0, (serial.stderr, load)

    lb_log = tmp_path / "loopback.csv"
    run = run_hil(cfg, sc, "pid")
    write_recorder_csv(lb_log, run.recorder.columns, run.recorder.rows())
    loopback = run_cli("identify", str(lb_log), "--config", str(cfg_path), "--json", timeout=600)
    assert loopback.returncode == 0, loopback.stderr

    a_all = json.loads(serial.stdout)
    assert a_all["segments"] >= 150, (a_all["segments"], load)  # >= 15 s of the excitation in the fit
    a = a_all["parameters"]
    b = json.loads(loopback.stdout)["parameters"]
    report = {k: (a[k]["value"], b[k]["value"], a[k]["se"], b[k]["se"]) for k in COMPARED}
    for k, (kind, bound) in IDENTIFICATION_TOLERANCE.items():
        diff = abs(a[k]["value"] - b[k]["value"])
        allowed = bound * abs(b[k]["value"]) if kind == "rel" else bound
        assert diff <= allowed, (k, report, f"fit {a_all['fit_percent']:.1f} %", load)
    # and both are the plant's (the virtual DSP simulates the config's plant)
    why = (report, f"fit {a_all['fit_percent']:.1f} %", load)
    assert a["rated_flow_l_min"]["value"] == pytest.approx(cfg.plant.rated_flow_m3_s * 6e4, rel=0.03), why
    assert abs(a["valve_null_bias_ma"]["value"] - cfg.plant.valve_null_bias_a * 1e3) < 0.05, why
    assert a["delay_samples"]["value"] >= b["delay_samples"]["value"] - 0.1, why
