"""Discretisation and the packed state-space filter against python-control."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
import scipy.signal

from headmotion.lti import (
    MAX_ORDER,
    DigitalFilter,
    SectionFilter,
    StateSpace,
    filter_dc_gain,
    filter_step,
)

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


# the Kalman estimator's E_x of the ideal preset (poles 0.24-2.5 Hz: within 1.6e-2 of z = 1)
KALMAN_EX = (
    [1008.784610119601, 14670.833271763653, 105577.76450782157, 127249.759495948],
    [
        1.0,
        46.60466490520382,
        1075.4831509631722,
        14670.83327176361,
        105577.76450782128,
        127249.75949594766,
    ],
)


@pytest.mark.parametrize("name", [*SYSTEMS, "Kalman E_x"])
def test_sections_are_sosfilt_of_the_tustin_equivalent(name: str) -> None:
    num, den = SYSTEMS.get(name, KALMAN_EX)
    ts = 0.001
    sections = SectionFilter.tustin(num, den, ts)
    z, p, k = scipy.signal.tf2zpk(num, den)
    sos = scipy.signal.zpk2sos(*scipy.signal.bilinear_zpk(z, p, k, fs=1 / ts))
    u = np.random.default_rng(7).standard_normal(3000)
    expected, _ = scipy.signal.sosfilt(sos, u, zi=scipy.signal.sosfilt_zi(sos) * 0.3)
    packed = sections.packed()
    state = sections.steady_state(0.3)
    ours = np.array([filter_step(packed, state, float(v)) for v in u])
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
    # the response is the continuous one at the Tustin-warped frequency
    w = 2 * np.pi * np.array([0.1, 1.0, 10.0, 100.0])
    warped = 2 / ts * np.tan(w * ts / 2)
    _, h = scipy.signal.sosfreqz(sos, worN=w * ts)
    np.testing.assert_allclose(
        h, np.polyval(num, 1j * warped) / np.polyval(den, 1j * warped), rtol=1e-9
    )
    assert filter_dc_gain(packed) == pytest.approx(num[-1] / den[-1], rel=1e-10)
    assert sections.dc_gain() == pytest.approx(num[-1] / den[-1], rel=1e-10)


def test_sections_keep_a_fifth_order_filter_near_z_1_well_conditioned() -> None:
    """One rounding of each coefficient (a relative 2^-52, random signs) moves the response of
    the Kalman estimator's E_x at 0.1 Hz: in direct form by more than 1e-6 (its estimation
    error, 1 - E_x, is 1.4e-4 there), as sections by less than 1e-10."""
    num, den = KALMAN_EX
    ts = 0.001
    w = 2 * np.pi * 0.1 * ts
    rng = np.random.default_rng(11)

    def rounding(values: np.ndarray) -> np.ndarray:
        return values * (1 + 2.0**-52 * rng.choice([-1.0, 1.0], values.shape))

    direct = DigitalFilter.from_state_space(StateSpace.from_tf(num, den).discretize(ts))
    exact = scipy.signal.freqz(direct.b, direct.a, worN=[w])[1][0]
    direct_moves = []
    sections = SectionFilter.tustin(num, den, ts)
    sos = np.column_stack(
        [
            np.ones(len(sections.sections)),
            sections.sections[:, :2],
            np.ones(len(sections.sections)),
            sections.sections[:, 2:],
        ]
    )
    reference = sections.gain * scipy.signal.sosfreqz(sos, worN=[w])[1][0]
    section_moves = []
    for _ in range(20):
        a = direct.a.copy()
        a[1:] = rounding(a[1:])
        direct_moves.append(abs(scipy.signal.freqz(rounding(direct.b), a, worN=[w])[1][0] - exact))
        spoiled = sos.copy()
        spoiled[:, [1, 2, 4, 5]] = rounding(sos[:, [1, 2, 4, 5]])
        section_moves.append(
            abs(sections.gain * scipy.signal.sosfreqz(spoiled, worN=[w])[1][0] - reference)
        )
    assert max(direct_moves) > 1e-6
    assert max(section_moves) < 1e-10
