"""Figures a control engineer would publish: the robustness figures' title clear of their
panels, human axis names (no config keys), the provenance line on every figure, progress
while they are drawn; identify's validation figure overlays the measured and simulated
positions. Each figure is caught as it is saved and inspected. In process."""

from __future__ import annotations

import matplotlib
import pytest

from conftest import shipped_config
from rtctl import __version__

matplotlib.use("Agg")


@pytest.fixture()
def saved(monkeypatch):
    """Every figure saved in the test, caught before it is written."""
    from matplotlib.figure import Figure

    figs = []
    real = Figure.savefig

    def catch(self, *args, **kwargs):
        figs.append(self)
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Figure, "savefig", catch)
    return figs


def _no_overlap(fig) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)     # the figure was closed after saving
    canvas.draw()
    r = canvas.get_renderer()
    title = fig._suptitle.get_window_extent(r) if fig._suptitle is not None else None
    for ax in fig.axes:
        if not ax.axison:
            continue
        box = ax.get_tightbbox(r)
        assert title is None or box.y1 <= title.y0 + 1, "the title overlaps a panel"


def _footer(fig) -> str:
    return " ".join(t.get_text() for t in fig.texts)


def test_robustness_figures_titles_clear_names_human_provenance_and_progress(tmp_path, saved):
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.robustness import run_campaign
    from rtctl.studies.robustness_output import write_figures
    from rtctl.studies.robustness_report import aggregate

    cfg = shipped_config()
    c = run_campaign(cfg, [load_scenario("step", cfg.plant.stroke_m)], ["pid"], 2, 1, workers=1, duration_s=3.0)
    calls = []
    paths = write_figures(c, aggregate(c), tmp_path, lambda done, total, name: calls.append((done, total, name)))
    assert [d for d, _, _ in calls] == list(range(1, len(paths) + 1)) and {t for _, t, _ in calls} == {len(paths)}
    assert len(saved) == len(paths) >= 2
    for fig in saved:
        _no_overlap(fig)
        assert f"rtctl {__version__}" in _footer(fig) and "testbed.yaml" in _footer(fig)
        for ax in fig.axes:
            assert "_" not in ax.get_xlabel(), ax.get_xlabel()      # rated flow (x nominal), not rated_flow_l_min


def test_identify_validation_figure_overlays_measured_and_simulated(tmp_path, saved):
    from rtctl.reference.scenario import load_scenario
    from rtctl.studies.hil_run import run_hil
    from rtctl.studies.identification.fit import held_spread, identify
    from rtctl.studies.identification.log import read_log
    from rtctl.studies.identification.output import plot_residuals
    from conftest import write_recorder_csv

    cfg = shipped_config()
    logs = {}
    for name, duration in (("identify", 8.0), ("validate", 4.0)):
        run = run_hil(cfg, load_scenario(name, cfg.plant.stroke_m), "pid", duration_s=duration)
        logs[name] = tmp_path / f"{name}.csv"
        write_recorder_csv(logs[name], run.recorder.columns, run.recorder.rows())
    fit = identify(read_log(logs["identify"], cfg.loop.period_s), cfg.model, resolution_m=cfg.encoder.resolution_m,
                   validation=read_log(logs["validate"], cfg.loop.period_s),
                   spread=held_spread(cfg.model, cfg.uncertainty))
    files = plot_residuals(fit, tmp_path / "out", "rtctl X | config testbed.yaml")
    assert [p.rsplit("/", 1)[1] for p in files] == ["residuals.png", "validation.png"]
    val = saved[-1]
    labels = {ln.get_label() for ln in val.axes[0].get_lines()}
    assert {"measured", "simulated"} <= labels
    assert "simulated - measured" in val.axes[1].get_ylabel()
    for fig in saved:
        assert "config testbed.yaml" in _footer(fig)
