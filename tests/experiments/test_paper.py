"""Acceptance of the paper preset: what the twin must reproduce, and how the gaps are reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from headmotion.experiments.paper import paper_reference
from headmotion.report.markdown import paper_report
from headmotion.report.tables import cells, tables_csv

# The project's workspace keeps the paper's Tables 1-2 as transcribed, in shared/reference/,
# beside the repository (not in it); the package carries a copy of them.
SHARED_REFERENCE = (
    Path(__file__).resolve().parents[3] / "shared" / "reference" / "paper_tables.json"
)


def test_packaged_reference_equals_shared_copy() -> None:
    """The packaged tables equal the project's shared copy, ``../shared`` beside the checkout."""
    if not SHARED_REFERENCE.exists():
        pytest.skip(
            f"{SHARED_REFERENCE} not found: it is the project workspace's transcription of the "
            "paper's Tables 1-2, kept beside the repository, not in it, so a clone outside the "
            "workspace lacks it; the packaged copy (src/headmotion/experiments/"
            "paper_tables.json) that every other test uses is checked against it only there"
        )
    assert paper_reference() == json.loads(SHARED_REFERENCE.read_text())


def test_dob_cuts_rms_force_error_by_at_least_the_papers_68_percent(paper_run) -> None:
    for row in paper_run.tables["table2"]:
        assert row["rms_reduction_pct"] >= 68.0, row


def test_table1_rms_within_factor_two_of_paper(paper_run) -> None:
    for row in paper_run.tables["table1"]:
        assert 0.5 <= row["rms_um"] / row["paper_rms_um"] <= 2.0, row


def test_every_paper_cell_has_a_ratio(paper_run) -> None:
    with_paper = [c for c in cells(paper_run.tables) if c.paper is not None]
    assert len(with_paper) == 6 * 2 + 6 * 4
    assert all(c.ratio is not None and c.ratio > 0 for c in with_paper)
    csv_text = tables_csv(paper_run.tables)
    assert csv_text.count("\n") == 1 + 6 * 2 + 6 * 6


def test_report_explains_every_cell_beyond_a_factor_of_one_and_a_half(
    paper_config, paper_run
) -> None:
    report = paper_report(paper_config, paper_run)
    section = report.split("## Cells beyond a factor of 1.5, one by one", 1)[1]
    outside = [
        c
        for c in cells(paper_run.tables)
        if c.ratio is not None and not (1 / 1.5 <= c.ratio <= 1.5)
    ]
    assert outside, "the paper preset has cells outside 1.5x; the report must discuss them"
    for cell in outside:
        heading = f"**{cell.table}, {cell.frequency_hz:g} Hz ±{cell.amplitude_mm:g} mm, {cell.mode}, {cell.metric}**"
        assert heading in section
        explanation = section.split(heading, 1)[1].split("\n- **", 1)[0]
        assert len(explanation) > 150
    inside = [
        c for c in cells(paper_run.tables) if c.ratio is not None and 1 / 1.5 <= c.ratio <= 1.5
    ]
    for cell in inside:
        assert (
            f"**{cell.table}, {cell.frequency_hz:g} Hz ±{cell.amplitude_mm:g} mm, {cell.mode}, {cell.metric}**"
            not in section
        )


def test_force_only_gap_is_attributed_to_the_published_gains(paper_config, paper_run) -> None:
    report = paper_report(paper_config, paper_run)
    for row in paper_run.tables["table2"]:
        linear = row["force_only"]["predicted_rms_n"]
        assert linear / row["paper"]["force_only"]["rms_n"] > 2.5  # a real gap, not noise
    assert "the published gains cannot produce this cell" in report


def test_true_and_measured_force_are_both_reported(paper_run) -> None:
    for row in paper_run.tables["table2"]:
        dob = row["with_dob"]
        # the measured error carries the sensor noise the true force does not
        assert dob["rms_true_n"] < dob["rms_n"]
        assert dob["contact_lost_s"] == 0.0
        assert row["no_control"]["contact_lost_s"] > 0.0


def test_window_is_stated(paper_run, paper_config) -> None:
    assert paper_run.tables["window_s"] == [
        paper_config.experiment.window_start_s,
        paper_config.experiment.duration_s,
    ]
