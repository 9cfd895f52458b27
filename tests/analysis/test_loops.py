"""The loop algebra against python-control interconnections built independently."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.analysis.loops import LoopModels
from headmotion.config import with_overrides
from headmotion.control.cascade import Mode
from tests.reference import compensated_loop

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


@pytest.mark.parametrize("stiffness_ratio", [0.5, 1.0, 2.0])
@pytest.mark.parametrize(
    "mode", [Mode.FORCE_DOB, Mode.FORCE_DOB3, Mode.FORCE_DOB3_LEAD, Mode.FORCE_KALMAN]
)
def test_compensating_modes_match_the_independent_loops(
    paper_config, mode: Mode, stiffness_ratio: float
) -> None:
    config = with_overrides(paper_config, {"membrane": {"stiffness_ratio": stiffness_ratio}})
    models = LoopModels.from_config(config)
    reference = compensated_loop(config, mode.label)
    response = np.array([reference(s) for s in 2j * np.pi * np.array(FREQUENCIES)])
    np.testing.assert_allclose(
        models.disturbance_to_force(mode, FREQUENCIES), response[:, 0, 0], rtol=1e-5
    )
    np.testing.assert_allclose(
        models.estimation_error(FREQUENCIES, mode), response[:, 1, 0], rtol=1e-5
    )
    # and the state-space closed loop is as stable as the reference (force+kf is not at 0.5)
    ours, theirs = ct.poles(models.closed_loop(mode)), ct.poles(reference)
    assert (max(ours.real) < 0) == (max(theirs.real) < 0)
    assert (max(theirs.real) < 0) == (mode != Mode.FORCE_KALMAN or stiffness_ratio > 0.5)


def test_learning_mode_is_the_lead_mode_plus_the_frozen_canceller(paper_config) -> None:
    """With the frequency frozen, force+dob3+lead+afc is force+dob3+lead with C_f + g s/(s^2 +
    w^2) per harmonic: its force error vanishes at the frozen frequency and its harmonics."""
    models = LoopModels.from_config(paper_config)
    nominal = paper_config.compensators.afc_nominal_hz
    harmonics = paper_config.compensators.afc_harmonics
    at = [nominal * h for h in range(1, harmonics + 1)]
    gain = np.abs(models.disturbance_to_force(Mode.FORCE_LEARNING, at))
    lead = np.abs(models.disturbance_to_force(Mode.FORCE_DOB3_LEAD, at))
    assert np.all(gain < 1e-6 * lead)
    off = [nominal * 1.5, 0.05, 1.0]
    assert np.all(np.isfinite(models.disturbance_to_force(Mode.FORCE_LEARNING, off)))


def test_the_models_are_built_once_per_configuration(paper_config, monkeypatch) -> None:
    """A second call with the same configuration, or one that differs only in the true
    membrane, builds nothing (counted by the Riccati solves of the LQR and the Kalman
    designs); its loops equal a fresh build's."""
    import scipy.linalg

    import headmotion.analysis.loops as loops

    calls = []
    solve = scipy.linalg.solve_continuous_are
    monkeypatch.setattr(
        scipy.linalg, "solve_continuous_are", lambda *a, **k: calls.append(1) or solve(*a, **k)
    )
    monkeypatch.setattr(loops, "_MEMO", type(loops._MEMO)())
    first = LoopModels.from_config(paper_config)
    built = len(calls)
    assert built >= 1
    again = LoopModels.from_config(paper_config)
    softer = with_overrides(
        paper_config, {"membrane": {"stiffness_ratio": 0.5, "damping_scale": 2.0}}
    )
    memo = LoopModels.from_config(softer)
    assert len(calls) == built  # nothing rebuilt
    assert again.compensators is first.compensators
    loops._MEMO.clear()
    fresh = LoopModels.from_config(softer)
    assert len(calls) > built
    frequencies = np.array([0.05, 0.2, 1.0, 4.0])
    for mode in (Mode.FORCE, Mode.FORCE_DOB, Mode.FORCE_KALMAN):
        np.testing.assert_array_equal(
            memo.disturbance_to_force(mode, frequencies),
            fresh.disturbance_to_force(mode, frequencies),
        )
    # and a change anywhere else is another configuration
    other = with_overrides(paper_config, {"dob": {"natural_frequency_hz": 3.0}})
    before = len(calls)
    LoopModels.from_config(other)
    assert len(calls) > before
