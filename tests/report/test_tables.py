"""Tables 1-2 beside the paper: the cells, their CSV and the terminal rendering."""

from __future__ import annotations

import csv
import io

import pytest
from rich.console import Console

from headmotion.report.tables import cells, render_tables, tables_csv


def force_cell(max_n: float, rms_n: float) -> dict[str, float]:
    return {
        "max_n": max_n,
        "rms_n": rms_n,
        "rms_true_n": rms_n,
        "max_true_n": max_n,
        "contact_lost_s": 0.0,
        "predicted_rms_n": rms_n * 1.1,
    }


TABLES = {
    "preset": "paper",
    "window_s": [20.0, 60.0],
    "table1": [
        {
            "frequency_hz": 0.1,
            "amplitude_mm": 1.0,
            "max_um": 40.0,
            "paper_max_um": 20.0,
            "rms_um": 25.0,
            "paper_rms_um": 0.0,  # no ratio against 0
            "predicted_rms_um": 24.0,
        }
    ],
    "table2": [
        {
            "frequency_hz": 0.1,
            "amplitude_mm": 1.0,
            "force_only": force_cell(0.02, 0.01),
            "with_dob": force_cell(0.008, 0.0025),
            "no_control": force_cell(1.0, 0.7),
            "rms_reduction_pct": 75.0,
            "paper": {
                "force_only": {"max_n": 0.01, "rms_n": 0.005},
                "with_dob": {"max_n": 0.004, "rms_n": 0.001},
            },
            "paper_rms_reduction_pct": 80.0,
        }
    ],
}


def test_every_number_is_a_cell_with_its_ratio() -> None:
    found = cells(TABLES)
    assert len(found) == 2 + 3 * 2  # table 1: max, rms; table 2: 3 modes x max, rms
    by_key = {(c.table, c.mode, c.metric): c for c in found}
    assert by_key[("table1", "force+dob", "max")].ratio == pytest.approx(2.0)
    assert by_key[("table1", "force+dob", "rms")].ratio is None  # the paper's value is 0
    assert by_key[("table1", "force+dob", "rms")].predicted == 24.0
    assert by_key[("table2", "force", "rms")].ratio == pytest.approx(2.0)
    assert by_key[("table2", "force+dob", "max")].ratio == pytest.approx(2.0)
    assert by_key[("table2", "none", "rms")].paper is None  # the paper has no such cell


def test_the_csv_has_one_readable_row_per_cell() -> None:
    rows = list(csv.DictReader(io.StringIO(tables_csv(TABLES))))
    assert len(rows) == len(cells(TABLES))
    assert list(rows[0]) == [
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
    first = rows[0]
    assert (first["table"], first["metric"], first["unit"]) == ("table1", "max", "um")
    assert float(first["simulated"]) == 40.0 and float(first["sim_over_paper"]) == 2.0
    none_rms = next(r for r in rows if r["mode"] == "none" and r["metric"] == "rms")
    assert none_rms["paper"] == "" and none_rms["sim_over_paper"] == ""


def test_the_terminal_tables_show_the_numbers_and_ratios() -> None:
    console = Console(record=True, width=200, color_system=None)
    render_tables(console, TABLES)
    text = console.export_text()
    assert "Table 1" in text and "Table 2" in text and "window 20-60 s" in text
    assert "0.1 Hz ±1 mm" in text
    assert "40.0" in text and "2.00" in text  # the max and its ratio
    assert "75.0%" in text and "80.0%" in text  # the RMS reduction beside the paper's
