"""The loop algebra against python-control interconnections built independently."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.analysis.loops import LoopModels
from headmotion.config import with_overrides
from headmotion.control.cascade import Mode

FREQUENCIES = [0.05, 0.1, 0.2, 1.0, 3.0]


def interconnected(models: LoopModels, with_dob: bool) -> ct.StateSpace:
    blocks = [
        ct.ss(models.inner_closed_loop, inputs="x_ref", outputs="x"),
        ct.ss(models.force_controller, inputs="e_f", outputs="u_f"),
        ct.ss(models.membrane, inputs="delta", outputs="F"),
        ct.ss(models.q_filter, inputs="x", outputs="q_x"),
        ct.ss(models.q_filter / models.nominal_membrane, inputs="F", outputs="q_f"),
        ct.summing_junction(["x", "-d"], "delta"),
        ct.summing_junction(["-F"], "e_f"),
        ct.summing_junction(["q_x", "-q_f"], "d_hat"),
        ct.ss(
            [], [], [], [[1.0, 1.0 if with_dob else 0.0]], inputs=["u_f", "d_hat"], outputs="x_ref"
        ),
        ct.summing_junction(["d_hat", "-d"], "error"),
    ]
    return ct.interconnect(blocks, inputs="d", outputs=["F", "error"])


@pytest.mark.parametrize("stiffness_ratio", [0.5, 0.8, 1.0, 2.0])
def test_disturbance_to_force_and_estimation_error(paper_config, stiffness_ratio: float) -> None:
    config = with_overrides(paper_config, {"membrane": {"stiffness_ratio": stiffness_ratio}})
    models = LoopModels.from_config(config)
    jw = 2j * np.pi * np.array(FREQUENCIES)
    for mode, with_dob in ((Mode.FORCE, False), (Mode.FORCE_DOB, True)):
        system = interconnected(models, with_dob)
        response = np.array([system(s) for s in jw])
        np.testing.assert_allclose(
            models.disturbance_to_force(mode, FREQUENCIES), response[:, 0, 0], rtol=1e-6
        )
        if with_dob:
            np.testing.assert_allclose(
                models.estimation_error(FREQUENCIES), response[:, 1, 0], rtol=1e-6
            )
    np.testing.assert_allclose(
        models.disturbance_to_force(Mode.NONE, FREQUENCIES), -models.membrane(jw), rtol=1e-12
    )


def test_nominal_dob_reduces_to_one_minus_gm_q(ideal_config) -> None:
    models = LoopModels.from_config(ideal_config)
    r = models.responses(FREQUENCIES)
    expected = -r["P_f"] * (1 - r["G_m"] * r["Q"]) / (1 + r["C_f"] * r["G_m"] * r["P_f"])
    np.testing.assert_allclose(
        models.disturbance_to_force(Mode.FORCE_DOB, FREQUENCIES), expected, rtol=1e-10
    )


def test_inner_loop_margins_of_the_design_notes(ideal_config) -> None:
    models = LoopModels.from_config(ideal_config)
    _, phase_margin, _, _, crossover, _ = ct.stability_margins(models.inner_open_loop)
    assert crossover / (2 * np.pi) == pytest.approx(26.2, abs=0.1)
    assert phase_margin == pytest.approx(92.6, abs=0.5)
