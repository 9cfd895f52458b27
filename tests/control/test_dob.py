"""The Q-filter and the DOB against python-control and closed-form results."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.control.dob import DisturbanceObserver, QFilter, dob_step

TS = 0.001
NUM, DEN = (24.27, 35.87), (1.0, 7.683, 19.0)


@pytest.mark.parametrize("q", [0.5, 1 / np.sqrt(2), 0.707, 1.0, 2.0])
@pytest.mark.parametrize("fn", [1.0, 4.0])
def test_cutoff_matches_bandwidth(fn: float, q: float) -> None:
    q_filter = QFilter(fn, q)
    # the -3 dB point of the paper's f_c is |Q| = 1/sqrt(2), i.e. -3.0103 dB
    bandwidth_hz = ct.bandwidth(
        q_filter.transfer_function(), dbdrop=20 * np.log10(np.sqrt(0.5))
    ) / (2 * np.pi)
    assert q_filter.cutoff_hz() == pytest.approx(bandwidth_hz, rel=1e-6)


def test_cutoff_equals_fn_only_for_butterworth() -> None:
    assert QFilter(4.0, 1 / np.sqrt(2)).cutoff_hz() == pytest.approx(4.0, rel=1e-12)
    assert QFilter(4.0, 1.0).cutoff_hz() > 4.0 * 1.2


def sine_components(signal: np.ndarray, t: np.ndarray, omegas: list[float]) -> list[complex]:
    """Least-squares phasors of ``signal`` at every frequency in ``omegas`` jointly."""
    columns = [np.ones_like(t)]
    for w in omegas:
        columns += [np.sin(w * t), np.cos(w * t)]
    coefficients, *_ = np.linalg.lstsq(np.column_stack(columns), signal, rcond=None)
    return [complex(coefficients[1 + 2 * i], coefficients[2 + 2 * i]) for i in range(len(omegas))]


@pytest.mark.parametrize("frequency_hz", [0.1, 0.5, 2.0, 4.0])
def test_exact_model_recovers_disturbance_with_one_minus_q_error(frequency_hz: float) -> None:
    """With P_f = P_fn the estimation error is exactly (Q - 1) d whatever x is."""
    observer = DisturbanceObserver(QFilter(4.0, 0.707), NUM, DEN, TS)
    w = 2 * np.pi * frequency_hz
    fine = 10
    t_fine = np.arange(round(8 / frequency_hz / TS) * fine + 1) * (TS / fine)
    d = 0.8 * np.sin(w * t_fine)
    x = 0.02 + 0.3 * np.sin(0.7 * w * t_fine + 0.4)  # any stage motion
    force = ct.forced_response(ct.tf(NUM, DEN), timepts=t_fine, inputs=x - d, initial_state=0.0)
    t = t_fine[::fine]
    p = observer.params()
    state = observer.initial_state(0.0, 0.0)
    estimate = np.array(
        [
            dob_step(p, state, float(xi), float(fi))
            for xi, fi in zip(x[::fine], force.outputs[::fine], strict=True)
        ]
    )
    error = estimate - d[::fine]
    last = t >= 4 / frequency_hz
    at_d, at_x = sine_components(error[last], t[last], [w, 0.7 * w])
    predicted = (QFilter(4.0, 0.707).transfer_function()(1j * w) - 1.0) * 0.8
    # the error at the frequency of d is (Q - 1) d, in magnitude and phase
    assert abs(at_d) == pytest.approx(abs(predicted), rel=2e-3)
    assert np.angle(at_d) == pytest.approx(np.angle(predicted), abs=2e-3)
    # nothing at the frequency of x: Q x - Q P_fn^-1 P_fn x cancels
    assert abs(at_x) < 1e-4 * abs(predicted)


def test_dc_estimate_is_x_minus_f_over_stiffness() -> None:
    observer = DisturbanceObserver(QFilter(4.0, 0.707), NUM, DEN, TS)
    assert observer.steady_estimate(0.5, 0.04) == pytest.approx(0.5 - 0.04 * 19.0 / 35.87)
    p = observer.params()
    state = observer.initial_state(0.5, 0.04)
    values = [dob_step(p, state, 0.5, 0.04) for _ in range(100)]
    np.testing.assert_allclose(values, observer.steady_estimate(0.5, 0.04), rtol=1e-9)


def test_q_inverse_is_q_over_pfn() -> None:
    observer = DisturbanceObserver(QFilter(4.0, 0.707), NUM, DEN, TS)
    num, den = observer.q_inverse_coefficients()
    w = np.logspace(-2, 2, 7)
    expected = QFilter(4.0, 0.707).transfer_function()(1j * w) / ct.tf(NUM, DEN)(1j * w)
    np.testing.assert_allclose(ct.tf(num, den)(1j * w), expected, rtol=1e-12)
