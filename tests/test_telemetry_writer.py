"""The telemetry ring (non-blocking, drops counted), its writer thread (CSV, UDP JSON) and its config."""

from __future__ import annotations

import json
import math
import socket

import numpy as np
import pytest

from conftest import build_controller
from rtctl.reference import RefSample
from rtctl.config.telemetry import parse_telemetry
from rtctl.core.schema import ConfigError, Reader
from rtctl.telemetry.records import read_csv
from rtctl.telemetry.writer import FIXED_COLUMNS, TelemetryRing, TelemetryWriter

TERMS = {0: ("pid_p", "pid_i", "pid_d"), 1: ("smc_s", "obs_e"), 2: ("smc_s", "dob_d_hat")}


def _fill(ring: TelemetryRing, n: int, ctl_id=lambda i: 0, start: int = 0) -> None:
    ref = RefSample()
    for i in range(start, start + n):
        ref.x_m = 0.01 + 1e-6 * i
        cid = ctl_id(i)
        terms = tuple(float(10 * cid + k) for k in range(len(TERMS[cid])))
        ring.record(i * 1e-3, ref, 0.02, math.nan, 5.0, 0.001, 0.001, cid, 2, 0, 1e-6, 50e-6, terms)


def test_ring_columns_are_the_hil_columns_then_daemon_then_term_union():
    ring = TelemetryRing(8, TERMS)
    assert ring.columns[:8] == ("t_s", "x_ref_m", "v_ref_m_s", "y_meas_m", "x_true_m", "force_n",
                                "u_cmd_a", "u_a")
    assert ring.columns[len(FIXED_COLUMNS):] == ("pid_p", "pid_i", "pid_d", "smc_s", "obs_e", "dob_d_hat")


def test_full_ring_drops_and_counts_never_overwrites():
    ring = TelemetryRing(8, TERMS)
    _fill(ring, 11)
    assert ring.dropped == 3 and ring.available() == 8
    rows = ring.take(100)
    assert np.allclose(rows[:, 0], np.arange(8) * 1e-3)  # the oldest 8 kept, in order
    _fill(ring, 5, start=11)  # room again after the take
    assert ring.dropped == 3 and np.allclose(ring.take(100)[:, 0], np.arange(11, 16) * 1e-3)


def test_take_wraps_around_in_order():
    ring = TelemetryRing(8, TERMS)
    got = []
    for chunk in range(5):
        _fill(ring, 6, start=6 * chunk)
        while ring.available():
            got.extend(ring.take(4)[:, 0])
    assert np.allclose(got, np.arange(30) * 1e-3) and ring.dropped == 0


def test_expand_puts_each_controllers_terms_in_its_columns():
    ring = TelemetryRing(16, TERMS)
    _fill(ring, 6, ctl_id=lambda i: i % 3)
    out = ring.expand(ring.take(16))
    col = {c: i for i, c in enumerate(ring.columns)}
    pid = out[0::3]
    assert np.allclose(pid[:, col["pid_i"]], 1.0) and np.isnan(pid[:, col["smc_s"]]).all()
    sob = out[1::3]
    assert np.allclose(sob[:, col["smc_s"]], 10.0) and np.allclose(sob[:, col["obs_e"]], 11.0)
    assert np.isnan(sob[:, col["pid_p"]]).all() and np.isnan(sob[:, col["dob_d_hat"]]).all()
    sdob = out[2::3]
    assert np.allclose(sdob[:, col["smc_s"]], 20.0) and np.allclose(sdob[:, col["dob_d_hat"]], 21.0)
    assert np.isnan(sdob[:, col["obs_e"]]).all()


def test_stale_term_slots_are_cleared_when_a_record_has_fewer_terms():
    ring = TelemetryRing(2, TERMS)
    _fill(ring, 2)  # PID, 3 terms, fills both slots
    ring.take(2)
    ref = RefSample()
    ring.record(0.0, ref, 0.0, 0.0, 0.0, math.nan, 0.0, 0, 4, 0, 0.0, 0.0, ())  # no terms (fault cycle)
    out = ring.expand(ring.take(1))
    assert np.isnan(out[0, len(FIXED_COLUMNS):]).all()


def test_writer_writes_every_record_as_csv_in_engineering_units(tmp_path):
    path = tmp_path / "log.csv"
    ring = TelemetryRing(64, TERMS)
    w = TelemetryWriter(ring, csv_path=path, idle_s=0.001)
    w.start()
    for k in range(10):
        _fill(ring, 30, ctl_id=lambda i: (i // 100) % 3, start=30 * k)
        while ring.available() > 32:  # the test plays a loop that never blocks: wait for room
            pass
    w.stop()
    assert ring.dropped == 0 and w.rows_written == 300
    header, rows = read_csv(path)
    assert header[:8] == ["t_s", "x_ref_mm", "v_ref_mm_s", "y_meas_mm", "x_true_mm", "force_n",
                          "u_cmd_ma", "u_ma"]
    assert header[8:13] == ["ctl_id", "state_id", "overruns", "latency_s", "compute_s"]
    assert rows.shape == (300, len(ring.columns))
    assert np.allclose(rows[:, 0], np.arange(300) * 1e-3)
    assert np.allclose(rows[:, 1], (0.01 + 1e-6 * np.arange(300)) * 1e3)   # mm
    assert np.allclose(rows[:, 7], 1.0) and np.isnan(rows[:, 4]).all()      # mA; NaN kept
    assert np.allclose(rows[:, 8], (np.arange(300) // 100) % 3)
    w.stop()  # idempotent


def test_udp_stream_is_plotjuggler_json(tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    ring = TelemetryRing(64, TERMS)
    w = TelemetryWriter(ring, udp_addr=rx.getsockname(), udp_every=5, idle_s=0.001)
    w.start()
    _fill(ring, 20)
    w.stop()
    msgs = [json.loads(rx.recv(65536)) for _ in range(4)]
    rx.close()
    assert w.udp_sent == 4 and w.udp_errors == 0
    assert [m["timestamp"] for m in msgs] == pytest.approx([0.0, 0.005, 0.010, 0.015])
    v = msgs[1]["rtctl"]
    assert v["y_meas_mm"] == pytest.approx(20.0) and v["u_ma"] == pytest.approx(1.0)
    assert "x_true_mm" not in v and "smc_s" not in v  # non-finite values are left out


def test_telemetry_section_defaults_and_one_line_errors():
    cfg = parse_telemetry(Reader("x.yaml", None, "telemetry"))
    assert cfg.udp_enabled is False and cfg.udp_host == "127.0.0.1" and cfg.log_path is None
    cfg = parse_telemetry(Reader("x.yaml", {"udp": {"enabled": True, "port": 9999}, "log_path": "a.csv"}, "telemetry"))
    assert cfg.udp_enabled and cfg.udp_port == 9999 and cfg.log_path == "a.csv"
    for bad, key in (({"ring_records": 3}, "telemetry.ring_records"), ({"udp": {"port": 0}}, "telemetry.udp.port"),
                     ({"udp_port": 1}, "telemetry.udp_port")):
        with pytest.raises(ConfigError) as e:
            parse_telemetry(Reader("x.yaml", bad, "telemetry"))
        assert str(e.value).startswith(f"x.yaml: {key}:") and "\n" not in str(e.value)


def test_writer_keeps_up_with_a_real_time_loop_without_drops(tmp_path):
    """2 s of the 1 kHz loop on the loopback plant into a ring of 0.3 s: nothing may be dropped."""
    from conftest import shipped_config
    from rtctl.drivers.backends.loopback import LoopbackDriver
    from rtctl.runtime.clock import MonotonicClock
    from rtctl.runtime.loop import ControlLoop
    from rtctl.runtime.slack_gate import SlackGate
    from rtctl.reference.program import ReferenceProgram

    cfg = shipped_config()
    dt = cfg.loop.period_s
    drv = LoopbackDriver(cfg.plant, cfg.encoder, dt, None, 0.03)
    drv.open()
    ctl = build_controller("pid", cfg, dt)
    ring = TelemetryRing(300, {0: ctl.term_names})
    loop = ControlLoop(drv, ctl, ReferenceProgram(0.035, 0.05), MonotonicClock(), period_s=dt,
                       limits=cfg.limits, sink=ring)
    w = TelemetryWriter(ring, csv_path=tmp_path / "log.csv", gate=SlackGate(loop))
    w.start()
    res = loop.run(2.0)
    w.stop()
    assert ring.dropped == 0 and w.rows_written == res.cycles + 1
    header, rows = read_csv(tmp_path / "log.csv")
    assert len(rows) == res.cycles + 1 and rows[-1, header.index("state_id")] == 3
