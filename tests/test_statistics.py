"""The Wilson interval against its closed form."""

from __future__ import annotations

import math

import pytest

from headmotion.statistics import wilson


def wilson_closed_form(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (57, 100)])
def test_wilson_interval_matches_its_closed_form(k, n) -> None:
    assert wilson(k, n) == pytest.approx(wilson_closed_form(k, n), abs=1e-12)


def test_no_runs_have_no_interval() -> None:
    low, high = wilson(0, 0)
    assert math.isnan(low) and math.isnan(high)
