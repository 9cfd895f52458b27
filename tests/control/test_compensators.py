"""The compensators' filters and estimators against closed forms and python-control."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from headmotion.config import Config, with_overrides
from headmotion.control.compensators import (
    KalmanDesign,
    LinearEstimator,
    binomial_q,
    motion_inverse,
    q_estimator,
)
from headmotion.control.dob import QFilter, dob_step
from tests.reference import independent_blocks, kalman_reference

TS = 0.001
FREQUENCIES_HZ = np.array([0.01, 0.1, 0.2, 1.0, 4.0, 20.0, 100.0])


def response(system: ct.LTI, frequency_hz: np.ndarray) -> np.ndarray:
    return np.array([complex(np.squeeze(system(2j * np.pi * f))) for f in frequency_hz])


@pytest.mark.parametrize("frequency_hz", [1.0, 4.0, 10.0])
def test_binomial_q_is_the_closed_form(frequency_hz: float) -> None:
    tau = 1 / (2 * np.pi * frequency_hz)
    s = 2j * np.pi * FREQUENCIES_HZ
    expected = (3 * tau * s + 1) / (tau * s + 1) ** 3
    num, den = binomial_q(frequency_hz)
    np.testing.assert_allclose(response(ct.tf(num, den), FREQUENCIES_HZ), expected, rtol=1e-12)
    # 1 - Q3 = tau^2 s^2 (tau s + 3)/(tau s + 1)^3
    np.testing.assert_allclose(
        1 - expected, tau**2 * s**2 * (tau * s + 3) / (tau * s + 1) ** 3, rtol=1e-9
    )


def test_binomial_q_has_a_double_zero_where_the_papers_q_has_one() -> None:
    """At low frequency |1 - Q| falls 20 dB/decade for the paper's Q, 40 for Q3."""
    paper = QFilter(4.0, 0.707).transfer_function()
    binomial = ct.tf(*binomial_q(4.0))
    low, lower = np.array([0.02]), np.array([0.002])
    for system, slope in ((paper, 10.0), (binomial, 100.0)):
        ratio = abs(1 - response(system, low)[0]) / abs(1 - response(system, lower)[0])
        assert ratio == pytest.approx(slope, rel=1e-2)
    # the same roll-off of the noise above the corner: both fall as 1/s (Q3) or 1/s^2 (Q);
    # at 4 Hz Q3 passes no more than 1.6x the paper's Q
    at = np.array([4.0])
    assert abs(response(binomial, at)[0]) < 1.6 * abs(response(paper, at)[0])


def test_linear_estimator_discretisation_is_control_sample_system(paper_config: Config) -> None:
    estimator = q_estimator(paper_config, binomial_q(4.0))
    position, force = estimator.discrete()
    references = estimator.transfer_functions()
    for ours, continuous in zip((position, force), references, strict=True):
        theirs = ct.sample_system(continuous, TS, method="tustin")
        discrete = ct.ss(ours.A, ours.B.reshape(-1, 1), ours.C.reshape(1, -1), ours.D, TS)
        z = np.exp(2j * np.pi * FREQUENCIES_HZ[FREQUENCIES_HZ < 400] * TS)
        np.testing.assert_allclose(
            [complex(np.squeeze(discrete(zi))) for zi in z],
            [complex(np.squeeze(theirs(zi))) for zi in z],
            rtol=1e-6,  # P_fn^-1 makes E_F ill-conditioned near z = 1
        )


def test_q_estimator_force_filter_is_q_over_the_nominal_membrane(paper_config: Config) -> None:
    q = binomial_q(4.0)
    estimator = q_estimator(paper_config, q)
    blocks = independent_blocks(paper_config)
    position_filter, force_filter = estimator.transfer_functions()
    expected = ct.tf(*q) / blocks["P_fn"]
    np.testing.assert_allclose(
        response(force_filter, FREQUENCIES_HZ), response(expected, FREQUENCIES_HZ), rtol=1e-9
    )
    np.testing.assert_allclose(
        response(position_filter, FREQUENCIES_HZ),
        response(ct.tf(*q), FREQUENCIES_HZ),
        rtol=1e-12,
    )


def test_compiled_binomial_estimator_error_is_one_minus_q3(paper_config: Config) -> None:
    """With the true membrane nominal, d_hat - d = (Q3 - 1) d, whatever the stage does."""
    estimator = q_estimator(paper_config, binomial_q(4.0))
    nominal = independent_blocks(paper_config)["P_fn"]
    frequency_hz, amplitude = 0.5, 0.8
    w = 2 * np.pi * frequency_hz
    fine = 10
    t_fine = np.arange(round(10 / frequency_hz / TS) * fine + 1) * (TS / fine)
    d = amplitude * np.sin(w * t_fine)
    x = 0.05 + 0.3 * np.sin(1.7 * w * t_fine + 0.4)
    force = ct.forced_response(nominal, timepts=t_fine, inputs=x - d).outputs
    p = estimator.params()
    state = estimator.initial_state(0.0, 0.0)
    estimate = np.array(
        [
            dob_step(p, state, float(xi), float(fi))
            for xi, fi in zip(x[::fine], force[::fine], strict=True)
        ]
    )
    t = t_fine[::fine]
    last = t >= 5 / frequency_hz
    columns = np.column_stack([np.ones(last.sum()), np.sin(w * t[last]), np.cos(w * t[last])])
    coefficients, *_ = np.linalg.lstsq(columns, (estimate - d[::fine])[last], rcond=None)
    measured = complex(coefficients[1], coefficients[2])
    tau = 1 / (2 * np.pi * 4.0)
    predicted = ((3 * tau * 1j * w + 1) / (tau * 1j * w + 1) ** 3 - 1) * amplitude
    assert abs(measured) == pytest.approx(abs(predicted), rel=3e-3)
    assert np.angle(measured) == pytest.approx(np.angle(predicted), abs=3e-3)


def test_kalman_estimator_is_that_of_control_lqe(paper_config: Config) -> None:
    design = KalmanDesign.from_config(paper_config)
    _, reference = kalman_reference(paper_config)
    ours = design.estimator_system()
    # the realisations differ (scipy's and python-control's tf2ss); the systems must not
    for column in (0, 1):
        np.testing.assert_allclose(
            response(ours[0, column], FREQUENCIES_HZ),
            response(reference[0, column], FREQUENCIES_HZ),
            rtol=1e-7,
        )
    np.testing.assert_allclose(
        np.sort_complex(ct.poles(ours)), np.sort_complex(ct.poles(reference)), rtol=1e-8
    )


def test_kalman_estimator_dc_gains_and_bandwidth(paper_config: Config) -> None:
    design = KalmanDesign.from_config(paper_config)
    estimator = design.estimator(paper_config)
    position_filter, force_filter = estimator.transfer_functions()
    k = paper_config.membrane.nominal_numerator[-1] / paper_config.membrane.nominal_denominator[-1]
    # a constant indentation: d_hat = x - F / k exactly
    assert float(np.real(position_filter(0))) == pytest.approx(1.0, rel=1e-9)
    assert float(np.real(force_filter(0))) == pytest.approx(1 / k, rel=1e-9)
    # four poles on the design bandwidth; the fifth cancels the membrane's zero (the
    # estimator inverts P_fn within its band)
    w = 2 * np.pi * paper_config.compensators.kalman_bandwidth_hz
    poles = sorted(ct.poles(design.estimator_system()), key=abs)
    np.testing.assert_allclose(np.abs(poles[1:]), w, rtol=0.15)
    zero = -paper_config.membrane.nominal_numerator[1] / paper_config.membrane.nominal_numerator[0]
    assert poles[0].real == pytest.approx(zero, rel=1e-3)
    assert np.all(np.real(poles) < 0)


def test_kalman_estimation_error_has_a_triple_zero(paper_config: Config) -> None:
    """With x = 0 and the nominal membrane, d_hat - d = (E_F P_fn - 1) d ~ s^3."""
    estimator = KalmanDesign.from_config(paper_config).estimator(paper_config)
    _, force_filter = estimator.transfer_functions()
    nominal = independent_blocks(paper_config)["P_fn"]
    error = response(force_filter * nominal, np.array([0.02, 0.002])) - 1
    assert abs(error[0] / error[1]) == pytest.approx(1000.0, rel=2e-2)


def test_kalman_bandwidth_follows_the_config(paper_config: Config) -> None:
    """Doubling the bandwidth cuts the low-frequency error (~ (s/w_b)^3: 8x for a bare triple
    integrator; the membrane's own slow poles take some of it)."""
    nominal = independent_blocks(paper_config)["P_fn"]

    def error_at(bandwidth_hz: float) -> float:
        config = with_overrides(
            paper_config, {"compensators": {"kalman_bandwidth_hz": bandwidth_hz}}
        )
        _, force_filter = KalmanDesign.from_config(config).estimator(config).transfer_functions()
        return float(abs(response(force_filter * nominal, np.array([0.2]))[0] - 1))

    assert 4.0 < error_at(3.0) / error_at(6.0) < 8.5
    assert 4.0 < error_at(1.5) / error_at(3.0) < 8.5


def test_motion_inverse_times_the_motion_loop_is_the_roll_off(paper_config: Config) -> None:
    gm = ct.feedback(independent_blocks(paper_config)["open_inner"], 1)
    rolloff_hz = 40.0
    h = ct.tf(*motion_inverse(gm, rolloff_hz))
    expected = 1 / (1 + 1j * FREQUENCIES_HZ / rolloff_hz)
    np.testing.assert_allclose(
        response(h, FREQUENCIES_HZ) * response(gm, FREQUENCIES_HZ), expected, rtol=1e-6
    )
    assert float(np.real(h(0))) == pytest.approx(1.0, rel=1e-12)
    assert np.all(ct.poles(h).real < 0)


def test_motion_inverse_refuses_a_non_minimum_phase_loop() -> None:
    with pytest.raises(ValueError, match="right half-plane"):
        motion_inverse(ct.tf([-1.0, 1.0], [1.0, 3.0, 2.0]), 40.0)


def test_estimator_settles_on_constant_inputs(paper_config: Config) -> None:
    estimator = LinearEstimator(binomial_q(4.0), ((1.0,), (10.0, 1.0)), TS)
    p = estimator.params()
    state = estimator.initial_state(0.4, 0.1)
    values = [dob_step(p, state, 0.4, 0.1) for _ in range(200)]
    np.testing.assert_allclose(values, 0.4 - 0.1, rtol=1e-9)
    assert estimator.steady_estimate(0.4, 0.1) == pytest.approx(0.3, rel=1e-12)
    assert math.isclose(estimator.ts, TS)
