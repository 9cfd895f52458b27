"""Sensor model and the reproducible noise stream against closed form and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from numba import njit

from headmotion.plant.noise import keyed_standard_normal, normal_pair, stream_key
from headmotion.plant.sensors import SensorModel, sensor_reading


@pytest.mark.parametrize(
    ("value", "step", "expected"),
    [(0.04004, 1e-4, 0.04), (0.00016, 1e-4, 0.0002), (-0.26, 0.1, -0.3), (0.123, 0.0, 0.123)],
)
def test_quantise(value: float, step: float, expected: float) -> None:
    p = SensorModel(resolution=step).params()
    assert sensor_reading(p, value, 0.0) == pytest.approx(expected, abs=1e-15)


def test_reading_statistics() -> None:
    p = SensorModel(noise_std=0.001, resolution=1e-5, bias=0.002).params()
    draws = np.array([normal_pair(11, k)[0] for k in range(50000)])
    readings = np.array([sensor_reading(p, 0.04, n) for n in draws])
    assert readings.mean() == pytest.approx(0.042, abs=3 * 0.001 / np.sqrt(50000) + 1e-5)
    assert readings.std() == pytest.approx(np.sqrt(0.001**2 + 1e-10 / 12), rel=0.02)
    assert np.allclose(readings / 1e-5, np.round(readings / 1e-5))


def test_noise_is_standard_normal_and_independent() -> None:
    pairs = np.array([normal_pair(2024, k) for k in range(100000)])
    for column in pairs.T:
        assert scipy.stats.kstest(column, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(pairs.T)[0, 1]) < 0.02
    lagged = np.corrcoef(pairs[1:, 0], pairs[:-1, 0])[0, 1]
    assert abs(lagged) < 0.02
    other_seed = np.array([normal_pair(2025, k)[0] for k in range(100000)])
    assert abs(np.corrcoef(pairs[:, 0], other_seed)[0, 1]) < 0.02


def test_noise_is_a_pure_function_of_seed_and_sample() -> None:
    assert normal_pair(5, 123456) == normal_pair(5, 123456)
    assert normal_pair(5, 1) != normal_pair(6, 1)


@njit
def first_draws(seed: int, n: int) -> np.ndarray:
    key = stream_key(seed)
    return np.array([keyed_standard_normal(key, k) for k in range(n)])


def test_single_draw_equals_first_of_the_pair() -> None:
    np.testing.assert_array_equal(first_draws(5, 100), [normal_pair(5, k)[0] for k in range(100)])
