"""Figures: shared helpers and the paper's Fig. 5 from simulated time series."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from headmotion.io import atomic_path
from headmotion.sim.scenario import SimulationResult

MODE_STYLE = {
    "none": ("no control", "tab:gray"),
    "force": ("force control only", "tab:orange"),
    "force+dob": ("force control with DOB", "tab:blue"),
}


def new_figure(
    rows: int, columns: int, size: tuple[float, float], **kwargs: Any
) -> tuple[Figure, list[Any]]:
    """A figure with a grid of axes, returned as a flat list."""
    figure, axes = plt.subplots(
        rows, columns, figsize=size, constrained_layout=True, squeeze=False, **kwargs
    )
    return figure, list(axes.ravel())


def fig5(results: dict[str, SimulationResult], frequency_hz: float, amplitude_mm: float) -> Figure:
    """Fig. 5 (a)-(c): force in every mode, force only vs with DOB, and the estimation error."""
    figure, axes = new_figure(3, 1, (9.0, 10.0))
    title = f"{frequency_hz:g} Hz, ±{amplitude_mm:g} mm sine head motion"
    ax = axes[0]
    for mode in ("none", "force", "force+dob"):
        if mode in results:
            label, color = MODE_STYLE[mode]
            r = results[mode]
            ax.plot(r.column("t_s"), r.column("force_measured_n"), color=color, lw=0.8, label=label)
    reference = next(iter(results.values()))
    ax.plot(
        reference.column("t_s"),
        reference.column("force_reference_n"),
        "k--",
        lw=1.0,
        label="desired",
    )
    ax.set(
        title=f"(a) Comparison among different methods, {title}",
        xlabel="time (s)",
        ylabel="measured contact force (N)",
    )
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[1]
    for mode in ("force", "force+dob"):
        if mode in results:
            label, color = MODE_STYLE[mode]
            r = results[mode]
            ax.plot(r.column("t_s"), r.column("force_measured_n"), color=color, lw=0.8, label=label)
    ax.plot(
        reference.column("t_s"),
        reference.column("force_reference_n"),
        "k--",
        lw=1.0,
        label="desired",
    )
    ax.set(
        title="(b) Force control only vs. force control with DOB",
        xlabel="time (s)",
        ylabel="measured contact force (N)",
    )
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[2]
    if "force+dob" in results:
        r = results["force+dob"]
        error_um = 1000.0 * (r.column("d_hat_mm") - r.column("d_mm"))
        ax.plot(r.column("t_s"), error_um, color="tab:blue", lw=0.8, label="d_hat - d")
        twin = ax.twinx()
        twin.plot(
            r.column("t_s"),
            r.column("d_mm"),
            color="tab:green",
            lw=0.8,
            alpha=0.6,
            label="d (head)",
        )
        twin.set_ylabel("head motion d (mm)", color="tab:green")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set(title="(c) Estimated disturbance error", xlabel="time (s)", ylabel="d_hat - d (µm)")
    ax.legend(loc="upper left", fontsize=8)
    return figure


def save_figure(figure: Figure, path: str | Path) -> None:
    """Save a figure as PNG atomically and release it."""
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=120)
    plt.close(figure)
