"""Figures that read at a glance: a fixed colour per controller, the reference dashed on top,
the disturbance force and d^ on disturbance runs, version and config in a corner."""

from __future__ import annotations

import matplotlib
import pytest

from conftest import shipped_config
from rtctl import __version__
from rtctl.studies.compare import run_compare, write_outputs
from rtctl.studies.plotting import COLORS, LABELS, REFERENCE_STYLE, build_figure
from rtctl.reference.scenario import load_scenario

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def runs():
    return run_compare(shipped_config(), load_scenario("disturbance-step"), rate_hz=500.0)


def _lines(fig):
    return [(ax, line) for ax in fig.axes for line in ax.get_lines()]


@pytest.mark.parametrize("subset", [("pid", "smc-sob", "smc-sdob"), ("pid", "smc-sdob"), ("smc-sob", "smc-sdob")])
def test_each_controller_has_its_colour_in_every_figure(runs, subset):
    from matplotlib.colors import to_hex

    fig = build_figure([runs[n] for n in subset], config=shipped_config())
    by_label = {}
    for _, line in _lines(fig):
        by_label.setdefault(line.get_label(), set()).add(to_hex(line.get_color()))
    for name in subset:
        assert by_label[LABELS[name]] == {COLORS[name].lower()}, name
    assert len({COLORS[n] for n in COLORS}) == len(COLORS)


def test_reference_is_dashed_and_on_top(runs):
    fig = build_figure(list(runs.values()), config=shipped_config())
    ax = fig.axes[0]
    ref = [line for line in ax.get_lines() if line.get_label() == "reference"]
    assert len(ref) == 1
    others = [line for line in ax.get_lines() if line is not ref[0]]
    assert ref[0].get_linestyle() == "--" and ref[0].get_color() == "black"
    assert all(ref[0].get_zorder() > o.get_zorder() for o in others)
    assert ref[0].get_zorder() == REFERENCE_STYLE["zorder"]


def test_disturbance_run_shows_the_force_and_d_hat(runs):
    fig = build_figure(list(runs.values()), config=shipped_config())
    labels = [ax.get_ylabel() for ax in fig.axes]
    d_label = r"$d$, $\hat d$ (m/s$^3$)"       # math, not "d^" in plain text
    assert "force (N)" in labels and d_label in labels
    d_ax = fig.axes[labels.index(d_label)]
    names = {line.get_label() for line in d_ax.get_lines()}
    assert rf"$\hat d$ {LABELS['smc-sdob']}" in names and r"$d$ from $F_d$ (model)" in names
    f_ax = fig.axes[labels.index("force (N)")]
    y = f_ax.get_lines()[0].get_ydata()
    assert y.max() - y.min() == pytest.approx(400.0, abs=1e-6)   # the scenario's 400 N step


def test_corner_names_version_config_and_scenario(runs, tmp_path):
    fig = build_figure(list(runs.values()), config=shipped_config())
    texts = " ".join(t.get_text() for t in fig.texts)
    assert f"rtctl {__version__}" in texts and "config testbed.yaml" in texts
    assert "scenario disturbance-step.yaml" in texts and "500 Hz" in texts
    written = write_outputs(runs, tmp_path, shipped_config())
    pngs = [p for p in written if p.suffix == ".png"]
    assert len(pngs) == 3 and all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)


def test_each_controllers_error_is_on_its_own_scale(runs):
    """PID's error (mm) and the SMCs' (um) each fill an axis of their own, none a flat line."""
    import numpy as np

    fig = build_figure(list(runs.values()), config=shipped_config())
    err_axes = [ax for ax in fig.axes if "x_d - y" in ax.get_ylabel()]
    assert len(err_axes) == 3
    for ax, name in zip(err_axes, runs):
        (line,) = [ln for ln in ax.get_lines() if ln.get_label() == LABELS[name]]
        y = np.asarray(line.get_ydata())
        lo, hi = ax.get_ylim()
        assert (np.nanmax(y) - np.nanmin(y)) > 0.5 * (hi - lo), name   # the trace spans its axis
    spans = [np.ptp(ax.get_ylim()) for ax in err_axes]
    assert max(spans) / min(spans) > 10.0      # scales that one shared axis could not show together
    for ax in fig.axes:
        assert "_" not in ax.get_ylabel().replace("$x_d - y$", "").replace("$F_d$", "")   # no raw keys
