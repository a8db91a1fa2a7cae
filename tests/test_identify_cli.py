"""`rtctl identify` as a user runs it: the excitation scenario, the outputs, and bad logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, run_cli, shipped_config, write_recorder_csv
from rtctl.config import load_config
from rtctl.reference import MultiSine, RefSample
from rtctl.reference.scenario import load_scenario
from rtctl.core.schema import ConfigError
from rtctl.studies.hil_run import run_hil
from rtctl.telemetry.records import read_csv


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """An identify run (24 s) and a shorter one for validation, as `rtctl hil --log` writes them."""
    tmp = tmp_path_factory.mktemp("identify")
    cfg = shipped_config()
    sc = load_scenario("identify", cfg.plant.stroke_m)
    out = {}
    for name, duration in (("run", None), ("val", 8.0)):
        run = run_hil(cfg, sc, "pid", duration_s=duration)
        assert run.result.fault is None
        path = tmp / f"{name}.csv"
        write_recorder_csv(path, run.recorder.columns, run.recorder.rows())
        out[name] = path
    out["dir"] = tmp
    return out


def test_identify_scenario_is_safe_and_exciting():
    """Within the stroke, the current and slew limits, about mid-stroke, tens of seconds."""
    cfg = shipped_config()
    sc = load_scenario("identify", cfg.plant.stroke_m)
    assert 10.0 <= sc.duration_s <= 40.0
    run = run_hil(cfg, sc, "pid")
    assert run.result.fault is None and run.end_stop_hits == 0
    y, u = run.recorder.column("y_meas_m"), run.recorder.column("u_a")
    assert 0.015 < y.min() and y.max() < 0.06                    # well inside 1.5-73.5 mm
    assert np.abs(u).max() < 0.6 * cfg.limits.current_limit_a
    assert np.abs(np.diff(u)).max() < 0.25 * 20e-3                # slew limit 20 mA/ms
    spectrum = np.abs(np.fft.rfft(u - u.mean()))
    f = np.fft.rfftfreq(len(u), 1e-3)
    assert spectrum[(f > 100) & (f < 250)].max() > 0.1 * spectrum[f < 50].max()   # spool-lag band


def test_multisine_derivatives_are_exact():
    ref = MultiSine(0.0375, [0.01, 0.003], [0.5, 7.0], t0_s=0.2, ramp_s=0.5)
    s, a, b = RefSample(), RefSample(), RefSample()
    h = 1e-6
    for t in (0.1, 0.35, 0.6, 1.3):
        ref.sample(t, s)
        ref.sample(t - h, a)
        ref.sample(t + h, b)
        assert s.v_m_s == pytest.approx((b.x_m - a.x_m) / (2 * h), rel=1e-5, abs=1e-9)
        assert s.a_m_s2 == pytest.approx((b.v_m_s - a.v_m_s) / (2 * h), rel=1e-5, abs=1e-7)
        assert s.j_m_s3 == pytest.approx((b.a_m_s2 - a.a_m_s2) / (2 * h), rel=1e-5, abs=1e-5)
    ref.sample(0.1, s)
    assert (s.x_m, s.v_m_s) == (0.0375, 0.0)


def test_multisine_scenario_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    base = yaml.safe_load((CONFIGS / "scenarios" / "identify.yaml").read_text())
    base["reference"]["amplitudes_mm"] = [1.0]
    bad.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match="amplitudes_mm: needs one entry per frequency"):
        load_scenario(str(bad))
    base["reference"]["amplitudes_mm"] = [40.0] * len(base["reference"]["frequencies_hz"])
    bad.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match="within the stroke"):
        load_scenario(str(bad), 0.075)


def test_identify_cli_writes_a_config_overlay_the_checker_accepts(logs, tmp_path):
    out = tmp_path / "out"
    proc = run_cli("identify", str(logs["run"]), "--validate", str(logs["val"]), "--out", str(out),
                   "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    params = res["parameters"]
    assert params["rated_flow_l_min"]["value"] == pytest.approx(6.70, rel=0.01)
    assert abs(params["valve_null_bias_ma"]["value"]) < 0.02
    assert params["spool_time_constant_ms"]["value"] == pytest.approx(2.0, rel=0.1)
    for p in params.values():
        assert p["se"] > 0.0 and p["total_se"] >= p["se"]
    corr = np.array(res["correlation"]["matrix"])
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)
    assert res["validation"]["fit_percent"] > 95.0
    assert "bulk_modulus_pa" in res["not_identified"]
    assert {Path(f).name for f in res["files"]} == {"model.yaml", "residuals.png", "validation.png"}
    model = out / "model.yaml"
    # the base by its shipped name, not a path into this installation (breaks on a reinstall)
    assert "\nextends: testbed.yaml\n" in model.read_text()
    again = run_cli("identify", str(logs["run"]), "--out", str(out))   # refused before the fit
    assert again.returncode == 2 and ": exists; refusing to overwrite" in again.stderr
    check = run_cli("check-config", str(model))
    assert check.returncode == 0, check.stderr
    cfg = load_config(model)
    assert cfg.model.rated_flow_m3_s == pytest.approx(params["rated_flow_l_min"]["value"] * 1e-3 / 60, rel=1e-5)
    assert cfg.model.valve_null_bias_a == pytest.approx(params["valve_null_bias_ma"]["value"] * 1e-3, abs=1e-8)
    assert cfg.plant.spool_time_constant_s == pytest.approx(params["spool_time_constant_ms"]["value"] * 1e-3,
                                                            rel=1e-5)
    narrowed = {r.name: r for r in cfg.uncertainty.ranges}
    flow = narrowed["rated_flow_l_min"]
    assert flow.kind == "factor" and 0.9 < flow.low < 1.0 < flow.high < 1.1   # vs [0.6, 1.4]
    assert "rtctl identify" in flow.basis
    assert narrowed["mass_kg"].low == 1.0 and narrowed["mass_kg"].high == 1.6   # not identified: as shipped
    # the plain text report and the `--out FILE.yaml` form
    text = run_cli("identify", str(logs["run"]), "--out", str(tmp_path / "m.yaml"), timeout=300)
    assert text.returncode == 0, text.stderr
    assert "rated_flow_l_min" in text.stdout and "correlation" in text.stdout
    assert (tmp_path / "m.yaml").is_file() and not (tmp_path / "residuals.png").exists()


def _rewrite(src: Path, dst: Path, transform) -> Path:
    header, rows = read_csv(src)
    header, rows = transform(list(header), rows.copy())
    with open(dst, "w") as f:
        f.write(",".join(header) + "\n")
        np.savetxt(f, rows, delimiter=",", fmt="%.9g")
    return dst


def test_metadata_lines_and_column_order_do_not_matter(logs, tmp_path):
    """The `#` metadata header of the packaging work, and columns selected by name."""
    def shuffle(header, rows):
        order = list(range(len(header)))[::-1]
        return [header[i] for i in order], rows[:, order]
    path = _rewrite(logs["val"], tmp_path / "meta.csv", shuffle)
    path.write_text("# rtctl 0.1.0\n# config: testbed.yaml\n" + path.read_text())
    proc = run_cli("identify", str(path), "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["parameters"]["rated_flow_l_min"]["value"] == pytest.approx(6.7, rel=0.02)


def test_skipped_periods_and_late_reads_do_not_break_the_fit(logs, tmp_path):
    """A daemon that overruns skips the missed periods (no rows for them) while the device
    holds the last current; a late wake-up reads a position that may be the device's next
    sample. `read_log` puts the skipped periods back with the current held and no position,
    and leaves late reads out of the comparison only, so such a log keeps its segments and
    fits as the complete one (shipped plant: 6.7 L/min, no bias, 2 ms)."""
    from rtctl.studies.identification.fit import SEGMENT_S, identify
    from rtctl.studies.identification.segments import cut_segments
    from rtctl.studies.identification.log import read_log

    rng = np.random.default_rng(7)
    def overrun(h, r):
        n = len(r)
        latency = np.zeros(n)
        late = rng.choice(n, n // 50, replace=False)       # 2 % of the reads 0.3-0.9 period late
        latency[late] = rng.uniform(0.3e-3, 0.9e-3, len(late))
        keep = np.ones(n, dtype=bool)
        for k in rng.choice(n - 4, n // 25, replace=False):  # 4 % of the cycles overrun by 1-3 periods
            keep[k + 1:k + 1 + rng.integers(1, 4)] = False
        keep[-1] = True
        return h + ["latency_s"], np.column_stack([r, latency])[keep]
    cfg = shipped_config()
    full = read_log(logs["run"], cfg.loop.period_s)
    path = _rewrite(logs["run"], tmp_path / "overruns.csv", overrun)
    log = read_log(path, cfg.loop.period_s)
    assert len(log.t_s) == len(full.t_s) and np.allclose(np.diff(log.t_s), cfg.loop.period_s)
    held = ~np.isfinite(log.y_m)
    assert 0.05 < held.mean() < 0.2 and not log.compared[held].any() and log.valid[held].all()
    n_full = cut_segments(full, SEGMENT_S, cfg.plant.stroke_m).count
    assert cut_segments(log, SEGMENT_S, cfg.plant.stroke_m).count >= 0.9 * n_full
    fit = identify(log, cfg.model, resolution_m=cfg.encoder.resolution_m)
    v = fit.values
    assert v["rated_flow_l_min"] == pytest.approx(6.7, rel=0.01), v
    assert abs(v["valve_null_bias_ma"]) < 0.05 and v["spool_time_constant_ms"] == pytest.approx(2.0, rel=0.1), v
    assert fit.samples < fit.segments * round(SEGMENT_S / cfg.loop.period_s)   # the held rows are not compared


STALLS = [(2.07, 10), (3.16, 30), (4.29, 5), (5.33, 30), (6.28, 10), (7.31, 30), (8.46, 30),
          (9.47, 10), (10.47, 10), (11.71, 30), (12.72, 5), (13.60, 5), (14.69, 5), (15.90, 20),
          (16.84, 30), (17.96, 30), (18.92, 30), (20.14, 10), (21.16, 5), (21.96, 30)]   # (s, ms)


def test_a_device_that_falls_behind_does_not_bias_the_fit(tmp_path):
    """A device that stalls sends no feedback and does not apply the commands that reach it
    meanwhile, while the host goes on logging them. Its own time of each sample in the log
    (`t_device_s`) shows every stall: the reads without a new sample are not compared, and a
    run of more than one of them breaks the log there. So 20 stalls of 5-30 ms in the 24 s
    identify run (`rtctl hil --inject dsp-stall@...`, the stale-feedback trip raised so the
    run goes on: the envelope's host stall raised to 100 ms) fit as the clean log does (6.7012 L/min, fit 99.1 %). Read without the
    device time, the same log gave 6.80 L/min (+1.5 %) at a fit of 91 %."""
    from rtctl.studies.identification.log import read_log

    cfg_path = tmp_path / "stalls.yaml"
    cfg_path.write_text(f"extends: {CONFIGS / 'testbed.yaml'}\nenvelope:\n  host_stall_ms: 100\n")
    log_path = tmp_path / "stalls.csv"
    inject = [a for at_s, ms in STALLS for a in ("--inject", f"dsp-stall@{at_s}:{ms / 1e3}")]
    hil = run_cli("hil", "--config", str(cfg_path), "--scenario", "identify", "--controller", "pid",
                  *inject, "--log", str(log_path), "--json")
    assert hil.returncode == 0, hil.stderr
    assert json.loads(hil.stdout)["fault"] is None
    header, rows = read_csv(log_path)
    t_device = rows[:, header.index("t_device_s")]
    stale = np.concatenate(([False], np.diff(t_device) == 0.0))
    assert stale.sum() >= sum(ms for _, ms in STALLS) - len(STALLS)   # every stall shows

    cfg = load_config(cfg_path)
    log = read_log(log_path, cfg.loop.period_s)
    assert not log.compared[:len(stale)][stale].any()     # no period was skipped: rows map 1:1
    proc = run_cli("identify", str(log_path), "--config", str(cfg_path), "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    flow = out["parameters"]["rated_flow_l_min"]["value"]
    assert flow == pytest.approx(6.7, rel=0.005), out["parameters"]
    assert out["fit_percent"] > 98.0 and out["segments"] >= 200, (out["fit_percent"], out["segments"])


def test_reads_without_a_new_sample_are_not_compared_and_longer_runs_break_the_log(tmp_path):
    """Row by row: a read whose device time did not advance is not compared; a run of more
    than MAX_STALE_READS of them, and the fresh read that ends it, is not valid (the device
    fell behind: which command it applied when is unknown), also where the log ends in one.
    A row with no device time (NaN) counts as fresh."""
    from rtctl.studies.identification.log import MAX_STALE_READS, read_log

    assert MAX_STALE_READS == 1
    ticks = [0, 1, 1, 2, 3, 3, 3, 4, 5, None, 6, 7, 8, 8, 8]     # device time, in periods
    stale = [0, 0, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]
    broken = [0, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 0, 1, 1]        # two runs of 2 stale reads
    path = tmp_path / "device_time.csv"
    lines = ["t_s,y_meas_mm,u_ma,t_device_s"]
    for k, tick in enumerate(ticks):
        t_dev = "nan" if tick is None else f"{tick * 1e-3:.3f}"
        lines.append(f"{k * 1e-3:.3f},{30.0 + k * 0.1:.3f},{1.0:.3f},{t_dev}")
    path.write_text("\n".join(lines) + "\n")
    log = read_log(path, 1e-3)
    assert log.valid.tolist() == [not b for b in broken]
    assert log.compared.tolist() == [not (s or b) for s, b in zip(stale, broken)]


@pytest.mark.parametrize("case, needle", [
    ("short", "too short"),
    ("flat", "no excitation"),
    ("saturated", "saturated"),
    ("columns", "no column 'u_ma'"),
    ("rate", "logged at 500 Hz, but the config's loop.rate_hz is 1000 Hz"),
    ("text", "unreadable row"),
    ("missing", "file not found"),
    ("directory", "is a directory"),
])
def test_bad_logs_are_one_line_exit_2(logs, tmp_path, case, needle):
    src = logs["val"]
    if case == "short":
        path = _rewrite(src, tmp_path / "x.csv", lambda h, r: (h, r[:800]))
    elif case == "flat":
        def flat(h, r):
            r[:, h.index("u_ma")] = 0.0
            r[:, h.index("y_meas_mm")] = 37.5
            return h, r
        path = _rewrite(src, tmp_path / "x.csv", flat)
    elif case == "saturated":
        def sat(h, r):
            r[:, h.index("u_ma")] = 20.0
            return h, r
        path = _rewrite(src, tmp_path / "x.csv", sat)
    elif case == "columns":
        path = _rewrite(src, tmp_path / "x.csv", lambda h, r: ([c if c != "u_ma" else "i_ma" for c in h], r))
    elif case == "rate":
        def slow(h, r):
            r[:, h.index("t_s")] *= 2.0
            return h, r
        path = _rewrite(src, tmp_path / "x.csv", slow)
    elif case == "text":
        path = tmp_path / "x.csv"
        path.write_text(src.read_text().replace("\n", "\nfoo,bar\n", 3))
    elif case == "missing":
        path = tmp_path / "nope.csv"
    else:
        path = tmp_path
    proc = run_cli("identify", str(path), timeout=120)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_bad_arguments_are_exit_2(logs, tmp_path):
    proc = run_cli("identify", str(logs["val"]), "--out", str(tmp_path / "a.yaml"),
                   "--model-out", str(tmp_path / "b.yaml"))
    assert proc.returncode == 2 and "give one" in proc.stderr
    (tmp_path / "file").write_text("x")
    proc = run_cli("identify", str(logs["val"]), "--out", str(tmp_path / "file"))
    assert proc.returncode == 2 and "not a directory" in proc.stderr
