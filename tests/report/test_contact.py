"""The figure of docs/models.md: the membrane's own separation and re-contact."""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.report.contact import release_figure, release_series


def test_release_series_separates_once_and_comes_back() -> None:
    series = release_series(load_config())
    apart = series["gap_mm"] > 0.0
    # one separation, one re-contact, and the force is 0 exactly while apart
    assert np.count_nonzero(np.diff(apart.astype(int))) == 2
    assert np.all(series["force_n"][apart] == 0.0) and np.all(series["force_n"] >= 0.0)
    # withdrawn to -30 um, the membrane still pushes before it lets go (not cut at x - d = 0)
    assert series["force_n"][series["indentation_mm"] < 0.0].max() > 0.05
    # while the tube is held apart, the free surface relaxes at P_f's zero, -35.87/24.27 rad/s
    t = series["time_s"]
    held = apart & (t > 0.5) & (t < 1.25)
    rate = np.polyfit(t[held], np.log(series["surface_mm"][held]), 1)[0]
    assert rate == pytest.approx(-35.87 / 24.27, rel=1e-3)
    assert release_figure(series).axes


def test_the_ideal_membrane_never_separates() -> None:
    series = release_series(load_config(preset="ideal"))
    assert np.all(series["gap_mm"] == 0.0) and series["force_n"].min() < 0.0
