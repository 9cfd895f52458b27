"""The adaptive canceller against scipy.signal.lfilter, python-control and closed forms."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
import scipy.signal

from headmotion.control.learning import STATE, AdaptiveCanceller, afc_step

TS = 0.001


def canceller(**changes: float) -> AdaptiveCanceller:
    values = dict(
        gain=5.0,
        harmonics=2,
        min_hz=0.1,
        max_hz=1.0,
        hysteresis_mm=0.05,
        limit_mm=1e9,
        leakage_per_s=0.0,
        ts=TS,
    )
    values.update(changes)
    return AdaptiveCanceller(**values)  # type: ignore[arg-type]


def run(block: AdaptiveCanceller, estimate: np.ndarray, error: np.ndarray) -> np.ndarray:
    p = block.params()
    s = block.initial_state(float(estimate[0]))
    return np.array(
        [afc_step(p, s, float(d), float(e)) for d, e in zip(estimate, error, strict=True)]
    )


@pytest.mark.parametrize("harmonics", [1, 2, 3])
def test_frozen_canceller_is_its_equivalent_filter(harmonics: int) -> None:
    """u[k] = g Ts sum_j e[j] cos(h w Ts (k - j)): per harmonic, the z-transform
    g Ts (1 - c z^-1)/(1 - 2 c z^-1 + z^-2) of g Ts cos(h w Ts n)."""
    block = canceller(harmonics=harmonics, frozen_hz=0.25)
    rng = np.random.default_rng(3)
    error = rng.standard_normal(5000) * 0.01
    ours = run(block, np.zeros_like(error), error)
    expected = np.zeros_like(error)
    for h in range(1, harmonics + 1):
        c = math.cos(h * 2 * np.pi * 0.25 * TS)
        expected += scipy.signal.lfilter(block.gain * TS * np.array([1, -c]), [1, -2 * c, 1], error)
    np.testing.assert_allclose(ours, expected, rtol=1e-7, atol=1e-12)
    sections = block.equivalent_sections(0.25)
    assert len(sections) == harmonics
    documented = sum(scipy.signal.lfilter(b, a, error) for b, a in sections)
    np.testing.assert_allclose(documented, expected, rtol=1e-12, atol=1e-15)
    n = np.arange(3000)
    impulse = np.zeros(3000)
    impulse[0] = 1.0
    closed_form = sum(
        block.gain * TS * np.cos(h * 2 * np.pi * 0.25 * TS * n) for h in range(1, harmonics + 1)
    )
    np.testing.assert_allclose(run(block, np.zeros(3000), impulse), closed_form, atol=1e-12)


def test_continuous_equivalent_matches_the_discrete_filter_off_resonance() -> None:
    block = canceller(harmonics=2)
    sections = block.equivalent_sections(0.25)
    continuous = block.transfer_function(0.25)
    for frequency_hz in (0.05, 0.4, 0.7, 2.0):  # well below Nyquist
        z = np.exp(2j * np.pi * frequency_hz * TS)
        # lfilter's (b, a) are polynomials in z^-1
        discrete = sum(
            np.sum(b * z ** -np.arange(len(b))) / np.sum(a * z ** -np.arange(len(a)))
            for b, a in sections
        )
        analog = complex(np.squeeze(continuous(2j * np.pi * frequency_hz)))
        assert discrete == pytest.approx(analog, rel=2e-2), frequency_hz


def test_internal_model_cancels_a_sine_through_a_static_plant() -> None:
    """e = r - k u with the canceller in the loop: the error at w goes to zero (the closed
    loop 1/(1 + k g s/(s^2 + w^2)) has a zero at j w), at the rate of its poles."""
    block = canceller(harmonics=1, frozen_hz=0.3)
    k = 1.0
    w = 2 * np.pi * 0.3
    p = block.params()
    s = block.initial_state(0.0)
    n = round(40.0 / TS)
    t = np.arange(n) * TS
    reference = 0.02 * np.sin(w * t + 0.3)
    error = np.zeros(n)
    output = 0.0
    for i in range(n):
        error[i] = reference[i] - k * output
        output = afc_step(p, s, 0.0, error[i])
    closed = 1 / (1 + k * block.transfer_function(0.3))
    decay = -max(ct.poles(closed).real)  # the slowest transient
    # (s^2 + w^2)/(s^2 + k g s + w^2), overdamped for k g > 2 w
    kg = k * block.gain
    assert decay == pytest.approx((kg - math.sqrt(kg**2 - 4 * w**2)) / 2, rel=1e-9)
    tail = t > 40.0 - 1 / 0.3
    # after 40 s the slowest transient is exp(-0.86 * 40) of its start: nothing is left
    assert np.max(np.abs(error[tail])) < 1e-9


@pytest.mark.parametrize("frequency_hz", [0.2, 0.25, 0.3, 0.5])
def test_frequency_estimate_converges_on_a_noisy_breath(frequency_hz: float) -> None:
    block = canceller()
    rng = np.random.default_rng(7)
    n = round(12 / frequency_hz / TS)
    t = np.arange(n) * TS
    estimate = 0.5 * np.sin(2 * np.pi * frequency_hz * t) + 0.2 + 0.01 * rng.standard_normal(n)
    p = block.params()
    s = block.initial_state(float(estimate[0]))
    for value in estimate:
        afc_step(p, s, float(value), 0.0)
    assert s[STATE.omega] == pytest.approx(2 * np.pi * frequency_hz, rel=1e-2)
    assert s[STATE.crossings] >= 10


def test_periods_outside_the_band_are_ignored() -> None:
    block = canceller(min_hz=0.1, max_hz=1.0)
    n = round(20 / TS)
    t = np.arange(n) * TS
    estimate = 0.5 * np.sin(2 * np.pi * 2.0 * t)  # 2 Hz: above max_hz
    outputs = run(block, estimate, np.full(n, 0.01))
    assert np.all(outputs == 0.0)  # no frequency, no feed-forward


def test_amplitude_is_limited_per_harmonic_and_non_finite_errors_skipped() -> None:
    block = canceller(harmonics=2, frozen_hz=0.25, limit_mm=0.1)
    p = block.params()
    s = block.initial_state(0.0)
    for _ in range(20000):
        afc_step(p, s, 0.0, 1.0)  # a large persistent error
    for h in range(2):
        assert math.hypot(s[STATE.cosine + h], s[STATE.sine + h]) <= 0.1 * (1 + 1e-12)
    before = s.copy()
    assert afc_step(p, s, 0.0, math.nan) == before[STATE.output]
    np.testing.assert_array_equal(s[STATE.cosine : STATE.cosine + 2], before[STATE.cosine :][:2])


def test_leakage_decays_the_amplitudes_at_its_rate() -> None:
    block = canceller(harmonics=1, frozen_hz=0.25, leakage_per_s=0.5)
    p = block.params()
    s = block.initial_state(0.0)
    s[STATE.cosine] = 1.0
    for _ in range(round(2.0 / TS)):
        afc_step(p, s, 0.0, 0.0)
    assert s[STATE.cosine] == pytest.approx(math.exp(-0.5 * 2.0), rel=1e-3)
