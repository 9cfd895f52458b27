"""The robustness map against closed-loop poles computed independently."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.analysis.robustness import robustness_map, with_membrane
from headmotion.config import with_overrides
from tests.reference import independent_blocks, loop_opened_at_reference


@pytest.fixture(scope="module")
def small_map(paper_config):
    config = with_overrides(paper_config, {"design": {"stiffness_points": 4, "damping_points": 4}})
    return config, robustness_map(config)


def test_stability_matches_independent_poles(small_map) -> None:
    config, result = small_map
    for i, k in enumerate(result["stiffness_ratios"]):
        for j, z in enumerate(result["damping_scales"]):
            blocks = independent_blocks(with_membrane(config, k, z))
            poles = ct.poles(ct.feedback(loop_opened_at_reference(blocks, True), 1))
            assert result["stable"][i][j] == bool(np.all(poles.real < 0)), (k, z)
            assert result["rightmost_pole_real"][i][j] == pytest.approx(
                np.max(poles.real), abs=1e-6
            )


def test_grid_spans_the_requested_range(small_map) -> None:
    _config, result = small_map
    assert result["stiffness_ratios"][0] == pytest.approx(0.25) and result["stiffness_ratios"][
        -1
    ] == pytest.approx(4.0)
    assert len(result["damping_scales"]) == 4
    assert 0 < result["stable_fraction"] < 1  # the low-stiffness, low-damping corner is unstable


def independent_rms(config, k: float, z: float, f: float, a: float) -> float:
    blocks = independent_blocks(with_membrane(config, k, z))
    gm = ct.feedback(blocks["open_inner"], 1)
    residual = 1 - gm * blocks["Q"]
    transfer = (
        blocks["P_f"]
        * residual
        / (residual + blocks["P_f"] * gm * (blocks["C_f"] + blocks["Q"] / blocks["P_fn"]))
    )
    return float(abs(transfer(2j * np.pi * f)) * a / np.sqrt(2))


def test_worst_case_is_the_largest_stable_prediction(small_map) -> None:
    config, result = small_map
    for worst in result["worst_case"]:
        f, a = worst["frequency_hz"], worst["amplitude_mm"]
        at_worst = independent_rms(config, worst["stiffness_ratio"], worst["damping_scale"], f, a)
        assert worst["rms_n"] == pytest.approx(at_worst, rel=1e-6)
        for i, k in enumerate(result["stiffness_ratios"]):
            for j, z in enumerate(result["damping_scales"]):
                if result["stable"][i][j]:
                    assert independent_rms(config, k, z, f, a) <= at_worst * (1 + 1e-9)
