"""Tables 1 and 2 beside the paper's numbers: flat rows, CSV and terminal rendering."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from typing import Any

from rich.console import Console
from rich.table import Table


@dataclass(frozen=True)
class Cell:
    """One simulated number beside the paper's (``paper`` is None where the paper has none)."""

    table: str
    frequency_hz: float
    amplitude_mm: float
    mode: str
    metric: str
    unit: str
    simulated: float
    paper: float | None
    predicted: float | None

    @property
    def ratio(self) -> float | None:
        """sim/paper."""
        if self.paper is None or self.paper == 0.0:
            return None
        return self.simulated / self.paper


def cells(tables: dict[str, Any]) -> list[Cell]:
    """Every cell of Tables 1 and 2, with the linear prediction where one exists."""
    out: list[Cell] = []
    for row in tables["table1"]:
        f, a = row["frequency_hz"], row["amplitude_mm"]
        out.append(
            Cell("table1", f, a, "force+dob", "max", "um", row["max_um"], row["paper_max_um"], None)
        )
        out.append(
            Cell(
                "table1",
                f,
                a,
                "force+dob",
                "rms",
                "um",
                row["rms_um"],
                row["paper_rms_um"],
                row["predicted_rms_um"],
            )
        )
    for row in tables["table2"]:
        f, a = row["frequency_hz"], row["amplitude_mm"]
        paper = row.get("paper") or {}
        for key, mode in (
            ("force_only", "force"),
            ("with_dob", "force+dob"),
            ("no_control", "none"),
        ):
            sim = row[key]
            ref = paper.get(key, {})
            out.append(Cell("table2", f, a, mode, "max", "N", sim["max_n"], ref.get("max_n"), None))
            out.append(
                Cell(
                    "table2",
                    f,
                    a,
                    mode,
                    "rms",
                    "N",
                    sim["rms_n"],
                    ref.get("rms_n"),
                    sim["predicted_rms_n"],
                )
            )
    return out


def tables_csv(tables: dict[str, Any]) -> str:
    """All cells as CSV: one row per (table, case, mode, metric)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "table",
            "frequency_hz",
            "amplitude_mm",
            "mode",
            "metric",
            "unit",
            "simulated",
            "paper",
            "sim_over_paper",
            "linear_prediction",
        ]
    )
    for cell in cells(tables):
        writer.writerow(
            [
                cell.table,
                cell.frequency_hz,
                cell.amplitude_mm,
                cell.mode,
                cell.metric,
                cell.unit,
                f"{cell.simulated:.6g}",
                "" if cell.paper is None else f"{cell.paper:.6g}",
                "" if cell.ratio is None else f"{cell.ratio:.4f}",
                "" if cell.predicted is None else f"{cell.predicted:.6g}",
            ]
        )
    return buffer.getvalue()


def _ratio(simulated: float, paper: float | None) -> str:
    if paper is None or paper == 0.0:
        return "-"
    ratio = simulated / paper
    style = "" if 1 / 1.5 <= ratio <= 1.5 else ("yellow" if 0.5 <= ratio <= 2.0 else "red")
    return f"[{style}]{ratio:.2f}[/]" if style else f"{ratio:.2f}"


def render_tables(console: Console, tables: dict[str, Any]) -> None:
    """Print Tables 1 and 2 beside the paper's numbers with the sim/paper ratio of every cell."""
    start, end = tables["window_s"]
    t1 = Table(
        title=f"Table 1: DOB estimation error d_hat - d (µm), preset '{tables['preset']}', "
        f"window {start:g}-{end:g} s",
        title_justify="left",
    )
    for name in (
        "case",
        "max sim",
        "max paper",
        "ratio",
        "RMS sim",
        "RMS paper",
        "ratio",
        "RMS linear",
    ):
        t1.add_column(name, justify="right")
    for row in tables["table1"]:
        t1.add_row(
            f"{row['frequency_hz']:g} Hz ±{row['amplitude_mm']:g} mm",
            f"{row['max_um']:.1f}",
            f"{row['paper_max_um']:.1f}",
            _ratio(row["max_um"], row["paper_max_um"]),
            f"{row['rms_um']:.1f}",
            f"{row['paper_rms_um']:.1f}",
            _ratio(row["rms_um"], row["paper_rms_um"]),
            f"{row['predicted_rms_um']:.1f}",
        )
    console.print(t1)
    t2 = Table(
        title="Table 2: contact-force error, measured (N); ratio = sim/paper",
        title_justify="left",
    )
    for name in (
        "case",
        "mode",
        "max sim",
        "max paper",
        "ratio",
        "RMS sim",
        "RMS paper",
        "ratio",
        "RMS linear",
        "RMS true F",
        "contact lost s",
    ):
        t2.add_column(name, justify="right")
    for row in tables["table2"]:
        case = f"{row['frequency_hz']:g} Hz ±{row['amplitude_mm']:g} mm"
        paper = row.get("paper") or {}
        for key, label in (
            ("force_only", "force"),
            ("with_dob", "force+dob"),
            ("no_control", "none"),
        ):
            sim = row[key]
            ref = paper.get(key, {})
            t2.add_row(
                case if key == "force_only" else "",
                label,
                f"{sim['max_n']:.4f}",
                f"{ref['max_n']:.4f}" if ref else "-",
                _ratio(sim["max_n"], ref.get("max_n")),
                f"{sim['rms_n']:.4f}",
                f"{ref['rms_n']:.4f}" if ref else "-",
                _ratio(sim["rms_n"], ref.get("rms_n")),
                f"{sim['predicted_rms_n']:.4f}",
                f"{sim['rms_true_n']:.4f}",
                f"{sim['contact_lost_s']:.1f}",
            )
        paper_reduction = row.get("paper_rms_reduction_pct")
        t2.add_row(
            "",
            "[bold]RMS reduction[/]",
            "",
            "",
            "",
            f"[bold]{row['rms_reduction_pct']:.1f}%[/]",
            f"{paper_reduction:.1f}%" if paper_reduction is not None else "-",
            "",
            "",
            "",
            "",
            end_section=True,
        )
    console.print(t2)
