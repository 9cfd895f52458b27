"""The robustness map checked in the simulator: stability and RMS agree at the cross-check points."""

from __future__ import annotations

import pytest

from headmotion.experiments.robustness import cross_check


@pytest.fixture(scope="module")
def rows(paper_config):
    return cross_check(paper_config)


def test_enough_points_on_both_sides(rows) -> None:
    assert len(rows) >= 5
    assert any(r["predicted_stable"] for r in rows) and any(not r["predicted_stable"] for r in rows)


def test_stability_agrees(rows) -> None:
    for row in rows:
        assert row["predicted_stable"] == row["simulated_stable"], row


def test_rms_agrees_within_five_percent_where_stable(rows) -> None:
    for row in rows:
        if row["predicted_stable"]:
            assert row["simulated_rms_n"] == pytest.approx(row["predicted_rms_n"], rel=0.05), row
