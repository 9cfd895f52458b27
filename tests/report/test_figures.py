"""Figures are written whole, as PNGs that read back, with the data they were given."""

from __future__ import annotations

import matplotlib.image
import numpy as np

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.plant.head import sine
from headmotion.report.figures import fig5, new_figure, save_figure
from headmotion.report.procedure import procedure_figure
from headmotion.sim.procedure import simulate_procedure
from headmotion.sim.scenario import simulate


def read_png(path) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(path)


def test_a_saved_figure_reads_back_at_its_size(tmp_path) -> None:
    figure, axes = new_figure(1, 2, (4.0, 2.0))
    assert len(axes) == 2
    axes[0].plot([0, 1], [0, 1])
    save_figure(figure, tmp_path / "sub" / "two.png")
    image = read_png(tmp_path / "sub" / "two.png")
    assert image.shape[:2] == (240, 480)  # 4 x 2 inches at 120 dpi
    assert [p.name for p in tmp_path.rglob("*")] == ["sub", "two.png"]  # no temporary left


def test_fig5_plots_every_mode_s_force_and_the_estimate_error(tmp_path) -> None:
    config = load_config(preset="paper")
    results = {
        mode.label: simulate(config, mode, sine(0.1, 1.0), 2.0, 0.0, record=True)
        for mode in (Mode.NONE, Mode.FORCE, Mode.FORCE_DOB)
    }
    figure = fig5(results, 0.1, 1.0)
    top = figure.axes[0]
    plotted = {line.get_label(): line for line in top.get_lines()}
    assert {"no control", "force control only", "force control with DOB", "desired"} <= set(plotted)
    np.testing.assert_array_equal(
        plotted["force control with DOB"].get_ydata(),
        results["force+dob"].column("force_measured_n"),
    )
    save_figure(figure, tmp_path / "fig5.png")
    assert read_png(tmp_path / "fig5.png").shape[:2] == (1200, 1080)


def test_the_procedure_figure_is_written(tmp_path) -> None:
    config = load_config()
    result = simulate_procedure(config, Mode.FORCE_DOB, sine(0.05, 0.5), record=True)
    figure = procedure_figure(result, config, "force+dob")
    assert len(figure.axes) >= 2
    save_figure(figure, tmp_path / "procedure.png")
    image = read_png(tmp_path / "procedure.png")
    assert image.ndim == 3 and image.shape[0] > 100
