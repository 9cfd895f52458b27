"""The PIDF against its continuous transfer function and its Tustin image."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.control.pid import PIDF, pid_step

TS = 0.001
FORCE_CONTROLLER = dict(kp=0.58, ki=6.72, kd=0.00724, tf=0.0171, ts=TS)


def continuous(kp: float, ki: float, kd: float, tf: float) -> ct.TransferFunction:
    s = ct.tf("s")
    return kp + ki / s + kd * s / (tf * s + 1)


def run(controller: PIDF, errors: np.ndarray) -> np.ndarray:
    p = controller.params()
    state = controller.initial_state()
    return np.array([pid_step(p, state, float(e), 0.0) for e in errors])


def test_equals_tustin_discretisation_of_eq4() -> None:
    controller = PIDF(**FORCE_CONTROLLER)
    errors = np.random.default_rng(0).standard_normal(3000) * 0.01
    reference = ct.forced_response(
        ct.sample_system(continuous(0.58, 6.72, 0.00724, 0.0171), TS, method="tustin"),
        inputs=errors,
    )
    np.testing.assert_allclose(run(controller, errors), reference.outputs, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("frequency_hz", [0.05, 0.2, 1.0, 5.0, 20.0])
def test_sine_response_matches_continuous_frequency_response(frequency_hz: float) -> None:
    controller = PIDF(**FORCE_CONTROLLER)
    w = 2 * np.pi * frequency_hz
    periods = 3
    n = round(periods / frequency_hz / TS)
    t = np.arange(n) * TS
    # a cosine input whose integral is a pure sine: no offset from the integrator's start
    out = run(controller, np.cos(w * t))
    expected = continuous(0.58, 6.72, 0.00724, 0.0171)(1j * w)
    # least-squares fit of the steady-state output on sin/cos over the last full period
    last = t >= (periods - 1) / frequency_hz
    basis = np.column_stack([np.cos(w * t[last]), -np.sin(w * t[last]), np.ones(last.sum())])
    (re, im, _), *_ = np.linalg.lstsq(basis, out[last], rcond=None)
    # Tustin warps frequency by (w T / 2) / tan(w T / 2): under 0.2% at 20 Hz
    assert abs(re + 1j * im) == pytest.approx(abs(expected), rel=2e-3)
    assert np.angle(re + 1j * im) == pytest.approx(np.angle(expected), abs=2e-3)


def test_backward_difference_when_filter_is_zero() -> None:
    controller = PIDF(kp=0.0, ki=0.0, kd=2.0, tf=0.0, ts=TS)
    out = run(controller, np.arange(10) * 0.5)
    np.testing.assert_allclose(out[1:], 2.0 * 0.5 / TS)


def test_antiwindup_holds_integral_and_limits_output() -> None:
    limited = PIDF(kp=1.0, ki=10.0, kd=0.0, tf=0.0, ts=TS, out_min=-1.0, out_max=1.0)
    errors = np.concatenate([np.full(5000, 5.0), np.full(3000, -0.5)])
    out = run(limited, errors)
    assert out.max() <= 1.0 and out.min() >= -1.0
    # the integral was held while saturated, so the output leaves the limit as soon as the
    # error reverses instead of unwinding 5 s of accumulated integral
    first_unsaturated = np.argmax(out[5000:] < 1.0)
    assert first_unsaturated <= 1
    unlimited = run(PIDF(kp=1.0, ki=10.0, kd=0.0, tf=0.0, ts=TS), errors)
    assert np.all(unlimited[5000:] > 1.0)  # without anti-windup it is still wound up 3 s later


def test_initial_state_is_equilibrium() -> None:
    controller = PIDF(**FORCE_CONTROLLER)
    state = controller.initial_state(output=0.3, error=0.0)
    p = controller.params()
    outputs = [pid_step(p, state, 0.0, 0.1) for _ in range(50)]
    np.testing.assert_allclose(outputs, 0.4)


def test_transfer_function_is_eq4() -> None:
    w = np.logspace(-2, 2, 9)
    ours = PIDF(**FORCE_CONTROLLER).transfer_function()(1j * w)
    np.testing.assert_allclose(
        ours, 0.58 + 6.72 / (1j * w) + 0.00724 * 1j * w / (0.0171 * 1j * w + 1), rtol=1e-12
    )
