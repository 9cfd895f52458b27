"""Figures and the table of ``headmotion compare``."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from rich.table import Table

from headmotion.analysis.loops import LoopModels
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.experiments.compare import REFERENCE_MODE, Comparison, Target, hardest_case
from headmotion.report.figures import new_figure
from headmotion.sim.kernel import RECORD_COLUMNS

COLORS = {
    "none": "#999999",
    "force": "#d62728",
    "force+dob": "#1f77b4",
    "force+dob3": "#2ca02c",
    "force+dob3+lead": "#9467bd",
    "force+kf": "#8c564b",
    "force+dob3+lead+afc": "#ff7f0e",
}


def comparison_table(comparison: Comparison) -> Table:
    """Per case and mode: RMS and max of the measured and true force error, the estimation
    error, contact loss and the procedure's success."""
    table = Table(title=f"Compensation modes ({comparison.preset} preset)", title_justify="left")
    for column in (
        "case",
        "mode",
        "RMS F (mN)",
        "RMS F true (mN)",
        "max F (mN)",
        "max F true (mN)",
        "est RMS (µm)",
        "contact lost (s)",
        "procedure",
        "vs force+dob",
    ):
        table.add_column(column, justify="left" if column in ("case", "mode") else "right")
    for case in comparison.cases:
        for i, (label, cell) in enumerate(case.modes.items()):
            ratio = comparison.ratios[label][case.name]
            procedure = (
                "-"
                if cell.procedure_success is None
                else ("ok" if cell.procedure_success else "fail")
            )
            best = label == comparison.best_mode
            table.add_row(
                case.name if i == 0 else "",
                f"[bold]{label}[/bold]" if best else label,
                f"{1e3 * cell.rms_n:.2f}",
                f"{1e3 * cell.rms_true_n:.2f}",
                f"{1e3 * cell.max_n:.2f}",
                f"{1e3 * cell.max_true_n:.2f}",
                f"{cell.est_rms_um:.1f}",
                f"{cell.contact_lost_s:.2f}",
                procedure,
                f"{ratio:.3f}",
                end_section=i == len(case.modes) - 1,
            )
    return table


def targets_table(targets: list[Target]) -> Table:
    """The targets, measured."""
    table = Table(title="Targets (best mode)", title_justify="left")
    for column in ("target", "measured", ""):
        table.add_column(column)
    for target in targets:
        table.add_row(
            target.description,
            target.measured,
            "[green]PASS[/green]" if target.passed else "[red]FAIL[/red]",
        )
    return table


def comparison_bars(comparison: Comparison) -> Figure:
    """RMS true-force error per case and mode (log scale)."""
    figure, (axis,) = new_figure(1, 1, (12.0, 5.5))
    labels = [m.label for m in comparison.modes if m != Mode.NONE]
    width = 0.8 / len(labels)
    x = np.arange(len(comparison.cases))
    for i, label in enumerate(labels):
        values = [1e3 * case.modes[label].rms_true_n for case in comparison.cases]
        axis.bar(
            x + (i - len(labels) / 2 + 0.5) * width,
            values,
            width,
            label=label,
            color=COLORS.get(label),
        )
    axis.set_yscale("log")
    axis.set_xticks(x, [case.name for case in comparison.cases], rotation=30, ha="right")
    axis.set_ylabel("RMS true-force error (mN)")
    axis.set_title(f"Every mode on every case; best: {comparison.best_mode}")
    axis.legend(fontsize=8, ncol=3)
    axis.grid(True, axis="y", which="both", alpha=0.3)
    return figure


def hardest_case_figure(comparison: Comparison) -> Figure:
    """The force error and the estimate over time on the case where force+dob does worst."""
    case = hardest_case(comparison)
    figure, axes = new_figure(2, 1, (11.0, 7.0), sharex=True)
    t_col = RECORD_COLUMNS.index("t_s")
    f_col = RECORD_COLUMNS.index("force_true_n")
    ref_col = RECORD_COLUMNS.index("force_reference_n")
    d_col = RECORD_COLUMNS.index("d_mm")
    dh_col = RECORD_COLUMNS.index("d_hat_mm")
    for label, result in case.results.items():
        if label == Mode.NONE.label:
            continue
        series = result.timeseries
        t = series[:, t_col]
        axes[0].plot(
            t,
            1e3 * (series[:, f_col] - series[:, ref_col]),
            lw=0.7,
            label=label,
            color=COLORS.get(label),
        )
        axes[1].plot(
            t,
            1e3 * (series[:, dh_col] - series[:, d_col]),
            lw=0.7,
            label=label,
            color=COLORS.get(label),
        )
    axes[0].set(ylabel="true force error (mN)", title=f"{case.name}: {case.label}")
    axes[1].set(ylabel="estimate error d_hat - d (µm)", xlabel="time (s)")
    for axis in axes:
        axis.axvspan(0.0, comparison.window_s[0], color="#eeeeee", lw=0, zorder=0)
        axis.legend(fontsize=8, ncol=3)
        axis.grid(True, alpha=0.3)
    return figure


def disturbance_response_figure(config: Config, modes: list[Mode]) -> Figure:
    """|F/D| of every mode from the linear analysis (the canceller frozen at its nominal
    frequency)."""
    models = LoopModels.from_config(config)
    grid = np.logspace(-2, 1.5, 400)
    figure, (axis,) = new_figure(1, 1, (9.0, 5.5))
    for mode in modes:
        response = np.abs(models.disturbance_to_force(mode, grid))
        axis.loglog(grid, 1e3 * response, label=mode.label, color=COLORS.get(mode.label))
    axis.set(xlabel="frequency (Hz)", ylabel="|F/D| (mN/mm)", title="Head motion to force")
    axis.axvspan(0.05, 0.5, color="#f3f3f3", lw=0, zorder=0)
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(fontsize=8)
    return figure


__all__ = [
    "REFERENCE_MODE",
    "comparison_bars",
    "comparison_table",
    "disturbance_response_figure",
    "hardest_case_figure",
    "targets_table",
]
