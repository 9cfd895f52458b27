"""Discretisation and the packed state-space filter against python-control."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
import scipy.signal

from headmotion.lti import MAX_ORDER, DigitalFilter, StateSpace, filter_step

SYSTEMS = {
    "membrane P_fn": ([24.27, 35.87], [1.0, 7.683, 19.0]),
    "Q-filter 4 Hz": ([1.0], [1.0 / (2 * np.pi * 4) ** 2, 1.0 / (0.707 * 2 * np.pi * 4), 1.0]),
    "Q/P_fn": (
        np.polymul([1.0], [1.0, 7.683, 19.0]).tolist(),
        np.polymul(
            [1.0 / (2 * np.pi * 4) ** 2, 1.0 / (0.707 * 2 * np.pi * 4), 1.0], [24.27, 35.87]
        ).tolist(),
    ),
    "biproper lead": ([2.0, 3.0], [1.0, 10.0]),
}


def run_packed(system: StateSpace, u: np.ndarray) -> np.ndarray:
    digital = DigitalFilter.from_state_space(system)
    p = digital.packed()
    state = np.zeros(MAX_ORDER)
    return np.array([filter_step(p, state, float(v)) for v in u])


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_discretisation_matches_sample_system(name: str, method: str) -> None:
    num, den = SYSTEMS[name]
    ts = 0.001
    ours = StateSpace.from_tf(num, den).discretize(ts, method)
    reference = ct.sample_system(ct.tf(num, den), ts, method=method)
    w = np.logspace(-1, np.log10(0.9 * np.pi / ts), 40)
    z = np.exp(1j * w * ts)
    ours_response = (
        ours.C
        @ np.linalg.solve(
            z[:, None, None] * np.eye(ours.order) - ours.A,
            np.broadcast_to(ours.B[:, None], (len(z), ours.order, 1)),
        )[..., 0].T
        + ours.D
    )
    np.testing.assert_allclose(ours_response, reference(z), rtol=1e-8)


@pytest.mark.parametrize("name", SYSTEMS)
def test_packed_filter_matches_forced_response(name: str) -> None:
    num, den = SYSTEMS[name]
    ts = 0.001
    rng = np.random.default_rng(3)
    u = rng.standard_normal(2000)
    ours = run_packed(StateSpace.from_tf(num, den).discretize(ts, "tustin"), u)
    reference = ct.forced_response(ct.sample_system(ct.tf(num, den), ts, method="tustin"), inputs=u)
    np.testing.assert_allclose(
        ours, reference.outputs, rtol=1e-9, atol=1e-9 * np.abs(reference.outputs).max()
    )


def test_filter_is_lfilter_with_explicit_state() -> None:
    num, den = SYSTEMS["Q/P_fn"]
    digital = DigitalFilter.from_state_space(
        StateSpace.from_tf(num, den).discretize(0.001, "tustin")
    )
    u = np.random.default_rng(5).standard_normal(500)
    zi = scipy.signal.lfilter_zi(digital.b, digital.a) * 0.3
    expected, _ = scipy.signal.lfilter(digital.b, digital.a, u, zi=zi)
    state = digital.steady_state(0.3)
    p = digital.packed()
    ours = [filter_step(p, state, float(v)) for v in u]
    np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-14)


def test_steady_state_is_equilibrium() -> None:
    system = StateSpace.from_tf([24.27, 35.87], [1.0, 7.683, 19.0]).discretize(0.001, "zoh")
    digital = DigitalFilter.from_state_space(system)
    state = digital.steady_state(0.021)
    p = digital.packed()
    outputs = [filter_step(p, state, 0.021) for _ in range(100)]
    np.testing.assert_allclose(outputs, 0.021 * 35.87 / 19.0, rtol=1e-10)
    assert system.dc_gain() == pytest.approx(35.87 / 19.0, rel=1e-12)


def test_order_limit() -> None:
    den = np.poly(-np.arange(1.0, MAX_ORDER + 2.0))
    system = StateSpace.from_tf([1.0], den).discretize(0.001)
    with pytest.raises(ValueError, match="MAX_ORDER"):
        DigitalFilter.from_state_space(system).packed()
