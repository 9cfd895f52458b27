"""Figures and tables of simulated procedures and of the fault campaign."""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure
from rich.table import Table

from headmotion.config import FAULT_KINDS, Config
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.report.figures import new_figure
from headmotion.sim.procedure import ProcedureResult

STEP_COLORS = {
    "a": "#e8e8e8",
    "b": "#d6e9f8",
    "c": "#fde2c8",
    "d": "#d9f2d0",
    "e": "#ece0f5",
}
SAFE_COLORS = {sup.HOLD: "#fff3a8", sup.RETRACT: "#ffc4c4", sup.DISABLE: "#b0b0b0"}


def _bands(axis: Any, t: np.ndarray, states: np.ndarray, modes: np.ndarray) -> None:
    """Shade the steps (a)-(e) and the safe states behind a panel."""
    if t.size == 0:
        return
    colors = [
        SAFE_COLORS.get(int(m)) if m != sup.ARMED else STEP_COLORS.get(steps.STEP_LETTERS[int(s)])
        for s, m in zip(states, modes, strict=True)
    ]
    start = 0
    for i in range(1, len(colors) + 1):
        if i == len(colors) or colors[i] != colors[start]:
            color = colors[start]
            if color:
                axis.axvspan(t[start], t[min(i, len(t) - 1)], color=color, lw=0, zorder=0)
            start = i


def procedure_figure(result: ProcedureResult, config: Config, title: str) -> Figure:
    """Force, positions, cutter and states of one procedure, with the steps shaded."""
    figure, axes = new_figure(4, 1, (10.0, 11.0), sharex=True)
    t = result.column("t_s")
    states = result.column("procedure_state")
    modes = result.column("supervisor_state")
    for axis in axes:
        _bands(axis, t, states, modes)
    ax = axes[0]
    ax.plot(t, result.column("force_measured_n"), color="tab:blue", lw=0.6, label="measured")
    ax.plot(t, result.column("force_true_n"), color="k", lw=0.9, label="true")
    ax.plot(t, result.column("force_reference_n"), "--", color="tab:green", lw=0.9, label="F_ref")
    ax.axhline(config.supervisor.force_trip_n, color="tab:orange", lw=0.8, ls=":", label="trip")
    ax.axhline(config.supervisor.force_limit_n, color="tab:red", lw=0.9, label="safety limit")
    top = max(config.supervisor.force_limit_n, float(np.nanmax(result.column("force_true_n"))))
    ax.set(ylabel="contact force (N)", ylim=(-0.05, 1.1 * top), title=title)
    ax.legend(loc="upper left", fontsize=8, ncol=5)
    ax = axes[1]
    ax.plot(t, result.column("x_mm"), color="tab:blue", lw=0.9, label="stage x")
    ax.plot(t, result.column("d_mm"), color="k", lw=0.9, label="membrane d")
    ax.plot(t, result.column("d_hat_mm"), "--", color="tab:purple", lw=0.8, label="DOB d_hat")
    ax.set(ylabel="position (mm)")
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax = axes[2]
    ax.plot(t, 1000.0 * result.column("relative_motion_mm"), color="tab:brown", lw=0.8)
    limit = 1000.0 * config.procedure.relative_motion_max_mm
    ax.axhline(limit, color="tab:red", lw=0.8, ls=":")
    ax.axhline(-limit, color="tab:red", lw=0.8, ls=":")
    ax.set(ylabel="relative motion (um)\nin (c)-(d)")
    ax = axes[3]
    ax.plot(t, result.column("cutter_mm"), color="tab:gray", lw=1.0, label="cutter")
    cutter = config.cutter
    for value, name in (
        (cutter.home_mm, "home"),
        (cutter.in_tube_mm, "in tube"),
        (cutter.out_mm, "out"),
    ):
        ax.axhline(value, color="k", lw=0.5, ls=":")
        ax.text(t[0] if t.size else 0.0, value, f" {name}", fontsize=7, va="bottom")
    alarms = result.column("alarms")
    hits = alarms != 0
    if np.any(hits):
        ax.plot(t[hits], np.full(int(hits.sum()), cutter.out_mm), "rv", ms=4, label="alarm")
    ax.set(xlabel="time (s)", ylabel="cutter (mm)")
    ax.legend(loc="upper left", fontsize=8)
    return figure


def timeline_table(result: ProcedureResult) -> Table:
    """The events of one procedure: time, state, new alarms."""
    table = Table(title="Timeline", title_justify="left")
    table.add_column("t (s)", justify="right")
    table.add_column("step")
    table.add_column("state")
    table.add_column("alarm")
    for event in result.events:
        letter = ""
        if event.state in steps.STATE_NAMES:
            letter = steps.STEP_LETTERS[steps.STATE_NAMES.index(event.state)]
        style = "red" if event.state in sup.MODE_NAMES[1:] else None
        table.add_row(f"{event.t_s:.3f}", letter, event.state, event.alarm, style=style)
    return table


def campaign_figure(summary: dict[str, Any], rows: dict[str, list[Any]]) -> Figure:
    """Per fault kind: the largest true force of every run, and the detection latency."""
    figure, axes = new_figure(1, 2, (12.0, 4.8))
    kinds = [k for k in FAULT_KINDS if k in summary["by_kind"]]
    kind_of = np.array(rows["kind"])
    force = np.array(rows["max_true_force_n"], dtype=float)
    ax = axes[0]
    for i, kind in enumerate(kinds):
        values = force[kind_of == kind]
        jitter = np.linspace(-0.25, 0.25, values.size) if values.size > 1 else np.zeros(1)
        ax.plot(i + jitter, values, ".", ms=3, color="tab:blue")
    ax.axhline(summary["force_limit_n"], color="tab:red", lw=1.0, label="safety limit")
    ax.set_xticks(range(len(kinds)), kinds, rotation=45, ha="right")
    ax.set(ylabel="largest true contact force (N)", title="Each run's largest true force")
    ax.legend(fontsize=8)
    ax = axes[1]
    latency = np.array([np.nan if v is None else v for v in rows["latency_samples"]], dtype=float)
    for i, kind in enumerate(kinds):
        values = latency[(kind_of == kind) & np.isfinite(latency)]
        if values.size:
            ax.plot(np.full(values.size, i), values, "_", ms=10, color="tab:blue")
        budget = summary["by_kind"][kind]["budget_samples"]
        ax.plot([i - 0.35, i + 0.35], [budget, budget], color="tab:red", lw=1.0)
    ax.set_xticks(range(len(kinds)), kinds, rotation=45, ha="right")
    ax.set(
        ylabel="detection latency (samples)",
        title="Latency (blue) and its budget (red)",
        yscale="symlog",
    )
    return figure


CAMPAIGN_COLUMNS = (
    "kind",
    "runs",
    "breaches",
    "undetected",
    "below threshold",
    "latency p50 (ms)",
    "p99 (ms)",
    "budget (samples)",
    "outcomes",
    "max true F (N)",
    "measure",
)
"""The columns of the campaign's table by kind, in the terminal and in Markdown."""


def _campaign_cells(kind: str, row: dict[str, Any]) -> list[str]:
    def milliseconds(value: float | None) -> str:
        return "-" if value is None else f"{value:.0f}"

    outcomes = ", ".join(f"{name} {count}" for name, count in row["outcomes"].items())
    return [
        kind,
        str(row["runs"]),
        str(row["breaches"]),
        str(row["undetected"]),
        str(row["below_threshold"]),
        milliseconds(row["latency_ms_p50"]),
        milliseconds(row["latency_ms_p99"]),
        str(row["budget_samples"]),
        outcomes,
        f"{row['max_true_force_n']:.3f}",
        row.get("measure") or "-",
    ]


def campaign_table(summary: dict[str, Any]) -> Table:
    """The campaign summary by fault kind."""
    table = Table(
        title=(
            f"Fault campaign ({summary['envelope']} envelope, with "
            f"{', '.join(summary['with']) or 'no hardware measure'}): {summary['runs']} runs, "
            f"mode {summary['mode']}, {summary['breaches']} breaches of "
            f"{summary['force_limit_n']} N, {summary['undetected']} undetected, "
            f"{summary['wall_s']:.1f} s"
        ),
        title_justify="left",
    )
    for column in CAMPAIGN_COLUMNS:
        table.add_column(column, justify="left" if column in ("kind", "outcomes") else "right")
    for kind, row in summary["by_kind"].items():
        table.add_row(*_campaign_cells(kind, row))
        if "without_measure" in row:
            table.add_row(
                *_campaign_cells(f"{kind} without {row['measure']}", row["without_measure"])
            )
    return table


def campaign_markdown(summary: dict[str, Any]) -> str:
    """The campaign summary as a Markdown table (for docs/safety.md)."""
    lines = [
        "| " + " | ".join(CAMPAIGN_COLUMNS) + " |",
        "|"
        + "|".join(
            "---" if c in ("kind", "outcomes", "measure") else "---:" for c in CAMPAIGN_COLUMNS
        )
        + "|",
    ]
    for kind, row in summary["by_kind"].items():
        lines.append("| " + " | ".join(_campaign_cells(kind, row)) + " |")
        if "without_measure" in row:
            cells = _campaign_cells(f"{kind} without {row['measure']}", row["without_measure"])
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
