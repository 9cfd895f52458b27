"""LQR tuning of the motion PID against control.lqr and the paper's printed gains."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.control.tuning import lqr_pid_gains

WEIGHTS = [25600.0, 1529.0, 0.019073]


def test_reproduces_published_gains_to_four_significant_digits() -> None:
    gains = lqr_pid_gains(2000.0, 500.0, WEIGHTS, 1.0)
    for value, published in ((gains.kp, 40.5069), (gains.ki, 160.0), (gains.kd, 0.0994)):
        assert float(f"{value:.4g}") == pytest.approx(float(f"{published:.4g}"), rel=1e-12)


@pytest.mark.parametrize(
    ("gain", "pole", "weights", "r"),
    [
        (2000.0, 500.0, WEIGHTS, 1.0),
        (800.0, 120.0, [100.0, 50.0, 0.1], 0.5),
        (5000.0, 0.0, [1e4, 1e3, 1.0], 2.0),
    ],
)
def test_matches_control_lqr(gain: float, pole: float, weights: list[float], r: float) -> None:
    # independent plant: the stage state [x_int, x, v] regulated to zero, u = -K z
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -pole]])
    B = np.array([[0.0], [0.0], [gain]])
    K, P, _ = ct.lqr(A, B, np.diag(weights), r)
    gains = lqr_pid_gains(gain, pole, weights, r)
    # for e = -x the PID on e is u = -K z, so [Ki, Kp, Kd] = K
    np.testing.assert_allclose([gains.ki, gains.kp, gains.kd], np.asarray(K).ravel(), rtol=1e-8)
    np.testing.assert_allclose(gains.riccati, P, rtol=1e-8)
    np.testing.assert_allclose(gains.sliding_weights, P @ np.array([0.0, 0.0, gain]), rtol=1e-10)


def test_riccati_matches_design_notes() -> None:
    P = lqr_pid_gains(2000.0, 500.0, WEIGHTS, 1.0).riccati
    notes = np.array(
        [[6481.1, 55.904, 0.080], [55.904, 14.073, 0.020253], [0.080, 0.020253, 4.97e-5]]
    )
    np.testing.assert_allclose(P, notes, rtol=2e-3)


def test_sliding_variable_is_r_times_pid_output() -> None:
    gains = lqr_pid_gains(2000.0, 500.0, WEIGHTS, 2.0)
    np.testing.assert_allclose(
        gains.sliding_weights, 2.0 * np.array([gains.ki, gains.kp, gains.kd]), rtol=1e-9
    )
