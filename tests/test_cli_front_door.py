"""One front door: every tool is an `rtctl` subcommand (report, tune, tune-robust,
identify-study, dsp) with a `--help` that explains it, the same option names as the others,
and bad arguments as one line and exit 2 before any work. In process where possible."""

from __future__ import annotations

import json
import time

import pytest

from rtctl import cli
from rtctl.cli import main
from rtctl.drivers.wire import protocol
from support.dsp import DspProcess, spin

NEW_COMMANDS = ("report", "tune", "tune-robust", "identify-study", "dsp")


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """`rtctl ARGV` in this process: exit code, stdout, stderr."""
    try:
        rc = main(list(argv))
    except SystemExit as exc:   # argparse: --help and usage errors
        rc = exc.code if isinstance(exc.code, int) else 2
    out, err = capsys.readouterr()
    return rc, out, err


def test_the_top_level_help_is_a_users_sentence_and_names_every_command(capsys):
    rc, out, _ = run(capsys, "--help")
    assert rc == 0
    text = " ".join(out.split())
    assert "rtctl controls the hydraulic servo" in text
    assert cli.__doc__.splitlines()[0] not in text   # not the module's developer docstring
    for name in NEW_COMMANDS + ("run", "hil", "robustness", "identify"):
        assert f"\n    {name} " in out or f"\n    {name}\n" in out, name
    assert "Exit codes" in text


@pytest.mark.parametrize("command", NEW_COMMANDS)
def test_help_of_each_new_command(capsys, command):
    rc, out, err = run(capsys, command, "--help")
    assert rc == 0 and err == ""
    assert out.startswith(f"usage: rtctl {command} ")
    description = " ".join(out.split("\n\n")[1].split())
    assert len(description) > 150, description   # what it does, its inputs and outputs


def test_no_argparse_left_in_the_study_modules():
    import inspect

    import rtctl.hil.dsp.cli
    import rtctl.studies.identification.study
    import rtctl.studies.robustness_report
    import rtctl.studies.tuning
    import rtctl.studies.tuning_robust

    for mod in (rtctl.studies.robustness_report, rtctl.studies.identification.study, rtctl.studies.tuning,
                rtctl.studies.tuning_robust, rtctl.hil.dsp.cli):
        src = inspect.getsource(mod)
        assert "argparse" not in src and "python -m rtctl.studies" not in src, mod.__name__


@pytest.fixture
def not_json(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("not json\n")
    return p


@pytest.fixture
def not_a_campaign(tmp_path):
    p = tmp_path / "other.json"
    p.write_text(json.dumps({"samples": 2, "results": []}))
    return p


BAD = [
    # (argv, a word the line must have); {tmp}: a directory, {txt}: not JSON, {other}: JSON of something else
    (["report"], "CAMPAIGN.json"),
    (["report", "{tmp}/none.json"], "file not found"),
    (["report", "{tmp}"], "is a directory"),
    (["report", "/dev/null"], "not a regular file"),
    (["report", "{txt}"], "not JSON"),
    (["report", "{other}"], "resolution_mm"),
    (["tune", "--rate-hz", "1e9"], "--rate-hz"),
    (["tune", "--config", "{tmp}/none.yaml"], "file not found"),
    (["tune", "--config", "{tmp}"], "not a regular file"),
    (["tune-robust", "--samples", "0"], "--samples"),
    (["tune-robust", "--workers", "many"], "--workers"),
    (["tune-robust", "--duration-s", "inf"], "--duration-s"),
    (["tune-robust", "--seed", "-1"], "--seed"),
    (["tune-robust", "--controller", "lqr"], "--controller"),
    (["tune-robust", "--first", "32"], "--first"),
    (["tune-robust", "--set", "smc-sdob.c3_1_s"], "KEY=VALUE"),
    (["tune-robust", "--set", "smc-sdob.c3_1_s=-5"], "c3_1_s"),
    (["tune-robust", "--model", "rated_flow_l_min=-1"], "rated_flow_l_min"),
    (["tune-robust", "--scenario", "no-such"], "unknown scenario"),
    (["tune-robust", "--summarise", "{tmp}"], "is a directory"),
    (["tune-robust", "--summarise", "{txt}"], "not a --log"),
    (["tune-robust", "--out", "{tmp}/no/such/dir/r.json"], "does not exist"),
    (["tune-robust", "--out", "{tmp}"], "not a regular file"),
    (["tune-robust", "--log", "/dev/null"], "not a regular file"),
    (["identify-study", "--samples", "-1"], "--samples"),
    (["identify-study", "--seed", "x"], "--seed"),
    (["identify-study", "--config", "{tmp}/none.yaml"], "file not found"),
    (["dsp"], "--transport"),
    (["dsp", "--transport", "serial", "--port", "pty", "--loop-rate-hz", "0"], "--loop-rate-hz"),
    (["dsp", "--transport", "serial", "--port", "pty", "--watchdog-ms", "nan"], "--watchdog-ms"),
    (["dsp", "--transport", "serial", "--port", "pty", "--node-id", "99"], "--node-id"),
    (["dsp", "--transport", "serial", "--port", "pty", "--initial-position-mm", "1e400"], "--initial-position-mm"),
    (["dsp", "--transport", "serial", "--port", "pty", "--initial-position-mm", "100"], "outside the stroke"),
    (["dsp", "--transport", "serial", "--port", "pty", "--heartbeat-rate-hz", "5000"], "--heartbeat-rate-hz"),
    (["dsp", "--transport", "serial", "--port", "pty", "--sched-fifo", "100"], "--sched-fifo"),
    (["dsp", "--transport", "serial", "--port", "pty", "--inject", "smoke@1"], "unknown fault"),
    (["dsp", "--transport", "serial", "--port", "pty", "--inject", "overrun@1"], "host-side"),
    (["dsp", "--transport", "serial", "--port", "pty", "--config", "{tmp}"], "not a regular file"),
    (["dsp", "--transport", "serial"], "--port"),
    (["dsp", "--transport", "can"], "--channel"),
    (["dsp", "--transport", "serial", "--port", "{tmp}/no-such-tty"], "no-such-tty"),
    # the renamed options of the existing commands, and outputs checked before the run
    (["robustness", "--duration-s", "1e9"], "--duration-s"),
    (["robustness", "--samples", "2", "--out", "{txt}"], "--out"),
    (["robustness", "--samples", "2", "--write-variant", "1", "{tmp}"], "--write-variant"),
    (["identify", "{txt}", "--model-out", "{tmp}/no/such/m.yaml"], "does not exist"),
    (["identify", "{txt}", "--out", "/proc/no-such-dir"], "--out"),
    (["ctl", "--timeout-s", "1e308", "status"], "--timeout-s"),
    (["run", "--duration-s", "-1"], "--duration-s"),
]


@pytest.mark.parametrize("argv, word", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_arguments_are_one_line_and_exit_2_before_any_work(capsys, tmp_path, not_json, not_a_campaign,
                                                               argv, word):
    argv = [a.format(tmp=tmp_path, txt=not_json, other=not_a_campaign) for a in argv]
    t0 = time.monotonic()
    rc, out, err = run(capsys, *argv)
    assert rc == 2, (rc, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl"), err
    assert word in lines[0] and "Traceback" not in err, err
    assert out == ""
    assert time.monotonic() - t0 < 20.0   # refused before any run


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A tiny campaign's JSON, as `rtctl robustness --json > campaign.json` writes it."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["-q", "robustness", "--samples", "2", "--seed", "3", "--controller", "pid", "--scenario", "step",
                   "--duration-s", "1.5", "--workers", "1", "--json", "--no-progress"])
    assert rc == 0
    path = tmp_path_factory.mktemp("campaign") / "campaign.json"
    path.write_text(buf.getvalue())
    return path


def test_report_prints_the_headline_rows_of_a_campaign(capsys, campaign):
    rc, out, err = run(capsys, "report", str(campaign))
    assert rc == 0, err
    rows = out.splitlines()
    assert rows[0].startswith("| experiment | metric | controller | nominal | p50 | p95 | worst |")
    assert "(of 2)" in rows[0]
    pid = [r for r in rows if r.startswith("| step | max error (mm) | PID |")]
    assert len(pid) == 1
    rc, out, err = run(capsys, "report", "--all", str(campaign))
    assert rc == 0, err
    assert "| step | PID | 2 samples:" in out and "steady-state error (mm)" in out


def test_tune_robust_runs_logs_and_summarises_the_same(capsys, tmp_path):
    log, doc = tmp_path / "runs.jsonl", tmp_path / "result.json"
    args = ("tune-robust", "--samples", "1", "--controller", "pid", "--scenario", "step", "--duration-s", "1.5",
            "--workers", "1", "--no-progress")
    rc, out, err = run(capsys, *args, "--log", str(log), "--out", str(doc))
    assert rc == 0, err
    assert out.splitlines()[0].startswith("pid       step ") and out.splitlines()[-1].startswith("objective ")
    written = json.loads(doc.read_text())
    assert len(log.read_text().splitlines()) == 1
    rc, out, err = run(capsys, "tune-robust", "--summarise", str(log), "--samples", "1", "--json")
    assert rc == 0, err
    again = json.loads(out)
    assert again["objective"] == written["objective"] and again["summary"] == written["summary"]


def test_tune_checks_the_config_then_prints_as_it_goes():
    from itertools import islice

    from conftest import CONFIGS
    from rtctl.studies.tuning import study_lines

    lines = list(islice(study_lines(CONFIGS / "testbed.yaml", quick=True), 3))
    assert lines[0].startswith("nominal model:") and "stable = True" in lines[1]
    assert lines[2].startswith("controller / case")


class RtctlDsp(DspProcess):
    COMMAND = ("-m", "rtctl", "dsp")


def test_rtctl_dsp_serves_a_host_on_a_pty():
    from rtctl.drivers.registry import make_driver

    with RtctlDsp("--transport", "serial", "--port", "pty", "--initial-position-mm", "30",
                  "--watchdog-ms", "2000") as dsp:
        assert dsp.ready["transport"] == "serial" and dsp.port.startswith("/dev/")
        with make_driver("serial", port=dsp.port, baud=921600) as d:
            assert d.request_param(protocol.PARAM_WATCHDOG_S) == pytest.approx(2.0, rel=1e-6)
            spin(d, 30, 0.0, enable=False)
            assert d.read().position_m == pytest.approx(0.030, abs=2e-5)
        events = dsp.all_events()
    ends = [e for e in events if e.get("event") == "exit"]
    assert len(ends) == 1 and int(ends[0]["rx_ok"]) > 0 and int(ends[0]["rx_errors"]) == 0
    assert dsp.proc.returncode == 0, dsp.proc.stderr.read()
