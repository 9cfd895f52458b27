"""The new compensation modes in the compiled simulator against the linear prediction.

On the ideal preset (no friction, noise or quantisation, contact kept) the steady-state RMS of
a sine is |T(jw)| A/sqrt(2) with T from :mod:`tests.reference`: python-control loops built
from the issue's formulas (Q3 in closed form, H = G_m^-1/(T s + 1), the Kalman estimator from
``control.lqe``), independently of ``headmotion.analysis``.

The 2e-3 tolerance is for the sampled loop (1 ms, the command held over the period) against the
continuous prediction: measured here, the deviations are at most 9.1e-4 (force+kf, 1 Hz) and
they do not depend on rounding. They did for force+kf while its fifth-order estimator ran as
one polynomial in z: one rounding of its coefficients moved the force RMS at 0.1 Hz by up to
0.3% and the estimation error by up to 5%, so the result depended on the CPU's LAPACK kernels
(0.00015435 N here against 0.00015487 N predicted). As second-order sections (lti.SectionFilter)
the same rounding moves them by about 1e-9 (tests/test_lti.py).
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.analysis.robustness import stiffness_robustness
from headmotion.config import Config, with_overrides
from headmotion.control.cascade import Mode
from headmotion.plant.head import sine
from headmotion.sim.scenario import simulate
from tests.reference import compensated_loop

LINEAR_MODES = [Mode.FORCE_DOB3, Mode.FORCE_DOB3_LEAD, Mode.FORCE_KALMAN]
CASES = [(0.1, 1.0), (0.2, 1.0), (1.0, 0.2)]


@pytest.mark.parametrize("mode", LINEAR_MODES, ids=lambda m: m.label)
def test_sine_rms_is_the_frequency_response(ideal_config: Config, mode: Mode) -> None:
    # the indentation floor is a one-sided limit (it binds at 1 Hz, where the force dips
    # below k x floor); the linear prediction is of the loop without it
    ideal_config = with_overrides(ideal_config, {"compensators": {"indentation_floor_mm": 0.0}})
    loop = compensated_loop(ideal_config, mode.label)
    for frequency_hz, amplitude in CASES:
        gains = np.abs(loop(2j * np.pi * frequency_hz)).ravel()
        metrics = simulate(ideal_config, mode, sine(frequency_hz, amplitude)).metrics
        assert metrics.contact_lost_s == 0.0
        expected_force = gains[0] * amplitude / np.sqrt(2)
        expected_um = 1000 * gains[1] * amplitude / np.sqrt(2)
        assert metrics.rms_true_force_error_n == pytest.approx(expected_force, rel=2e-3)
        assert metrics.rms_estimation_error_um == pytest.approx(expected_um, rel=2e-3)


def test_every_new_mode_beats_the_papers_dob_at_the_hardest_case(ideal_config: Config) -> None:
    paper = simulate(ideal_config, Mode.FORCE_DOB, sine(0.2, 1.0)).metrics
    for mode in [*LINEAR_MODES, Mode.FORCE_LEARNING]:
        ours = simulate(ideal_config, mode, sine(0.2, 1.0)).metrics
        assert ours.rms_true_force_error_n < paper.rms_true_force_error_n / 3, mode.label


def test_the_canceller_removes_a_periodic_motion(ideal_config: Config) -> None:
    """The internal model principle: with the frequency learned, the force error left at the
    breathing frequency goes to zero; what stays is the transient of the learning."""
    motion = sine(0.25, 1.0)
    lead = simulate(
        ideal_config, Mode.FORCE_DOB3_LEAD, motion, duration_s=120.0, window_start_s=90.0
    )
    learning = simulate(
        ideal_config, Mode.FORCE_LEARNING, motion, duration_s=120.0, window_start_s=90.0
    )
    assert learning.metrics.contact_lost_s == 0.0
    assert learning.metrics.rms_true_force_error_n < 0.05 * lead.metrics.rms_true_force_error_n


@pytest.mark.parametrize("stiffness_ratio", [0.5, 2.0])
def test_stiffness_robustness_of_design_is_seen_in_simulation(
    paper_config: Config, stiffness_ratio: float
) -> None:
    """``headmotion design`` finds every mode but force+kf stable for P_f = k P_fn, k in
    [0.5, 2]: the simulator (friction, noise, one-sided contact) agrees, and force+kf's
    instability at k = 0.5 shows as a growing force error that loses contact."""
    config = with_overrides(paper_config, {"membrane": {"stiffness_ratio": stiffness_ratio}})
    modes = [*LINEAR_MODES, Mode.FORCE_LEARNING]
    linear = stiffness_robustness(paper_config, modes)
    for mode in LINEAR_MODES:  # the independent loop agrees at this end of the range
        poles = ct.poles(compensated_loop(config, mode.label))
        assert (max(poles.real) < 0) == (linear[mode.label]["stable"] or stiffness_ratio == 2.0)
    motion = sine(0.2, 1.0)
    paper = simulate(config, Mode.FORCE_DOB, motion, duration_s=90.0, window_start_s=45.0)
    for mode in modes:
        metrics = simulate(config, mode, motion, duration_s=90.0, window_start_s=45.0).metrics
        if linear[mode.label]["stable"]:
            assert metrics.contact_lost_s == 0.0, mode.label
            assert metrics.rms_true_force_error_n < paper.metrics.rms_true_force_error_n / 3
        elif stiffness_ratio == 0.5:
            assert metrics.contact_lost_s > 0.0, mode.label
