"""One overwrite policy: every output of every command refuses an existing file unless
`--overwrite`, with one line and exit 2, checked before the work (the file is untouched and
no run happened: each case would take seconds to minutes if it ran). In process."""

from __future__ import annotations

import time

import pytest

from conftest import run_captured

KEEP = "hand-edited, must survive\n"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    return run_captured(capsys, *argv)


def _log(tmp_path):
    p = tmp_path / "run.csv"
    p.write_text("t_s,x_m\n0,0\n")
    return p


# (argv with {f} the existing file / {d} its directory, the file's name relative to {d})
CASES = [
    (["hil", "--plot", "{f}"], "run.png"),
    (["hil", "--log", "{f}"], "run-log.csv"),
    (["compare", "--scenario", "step", "--out", "{d}"], "step-1000hz-pid-vs-smc-sdob.png"),
    (["compare", "--scenario", "step", "--out", "{d}"], "step-1000hz.md"),
    (["identify", "{log}", "--model-out", "{f}"], "rig-id.yaml"),
    (["identify", "{log}", "--out", "{d}"], "residuals.png"),
    (["identify", "{log}", "--out", "{d}"], "model.yaml"),
    (["tune-robust", "--samples", "2", "--out", "{f}"], "result.json"),
    (["robustness", "--samples", "2", "--out", "{d}"], "campaign.json"),
    (["robustness", "--samples", "2", "--write-variant", "0", "{f}"], "variant.yaml"),
    (["dbc", "--out", "{f}"], "rtctl.dbc"),
    (["init", "{f}"], "rig.yaml"),
]


@pytest.mark.parametrize("argv, name", CASES, ids=[f"{a[0]}-{n}" for a, n in CASES])
def test_an_existing_output_is_refused_before_any_work(capsys, tmp_path, argv, name):
    target = tmp_path / name
    target.write_text(KEEP)
    log = _log(tmp_path)
    args = [a.format(f=target, d=tmp_path, log=log) for a in argv]
    t0 = time.perf_counter()
    rc, out, err = run(capsys, *args)
    assert rc == 2, (out, err)
    assert err.count("\n") == 1 and f"{target}: exists; refusing to overwrite it (give --overwrite" in err, err
    assert target.read_text() == KEEP
    assert time.perf_counter() - t0 < 5.0   # nothing ran: a run, fit or campaign takes longer


def test_overwrite_replaces_a_plot(capsys, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "run.png"
    png.write_text(KEEP)
    rc, _, err = run(capsys, "hil", "--duration-s", "0.5", "--plot", str(png), "--overwrite")
    assert rc == 0, err
    assert png.read_bytes().startswith(b"\x89PNG")
