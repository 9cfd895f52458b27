"""The force sensor and the stage encoder: bias, white noise and quantisation.

Both sensors share one model, ``reading = quantise(true + bias + std * n)`` with ``n`` a standard
normal draw supplied by the caller (the simulator's reproducible noise stream), so the sensor
itself holds no random state and the same function serves a batch of scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config

# parameter layout
NOISE_STD = 0
RESOLUTION = 1
BIAS = 2
INV_RESOLUTION = 3  # 0 when there is no quantisation
N_PARAMS = 4


@dataclass(frozen=True)
class SensorModel:
    """A sensor with a constant bias, white noise and a quantisation step (0 = none)."""

    noise_std: float = 0.0
    resolution: float = 0.0
    bias: float = 0.0

    @classmethod
    def force_sensor(cls, config: Config) -> SensorModel:
        """The force sensor of ``config``, in N."""
        sensor = config.force_sensor
        return cls(sensor.noise_std_n, sensor.resolution_n, sensor.bias_n)

    @classmethod
    def encoder(cls, config: Config) -> SensorModel:
        """The stage encoder of ``config``, in mm."""
        return cls(config.encoder.noise_std_mm, config.encoder.resolution_mm, 0.0)

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`sensor_reading`."""
        inverse = 1.0 / self.resolution if self.resolution > 0.0 else 0.0
        return np.array([self.noise_std, self.resolution, self.bias, inverse], dtype=float)


@njit(cache=True, inline="always", error_model="numpy")
def sensor_reading(p: NDArray[np.float64], true_value: float, standard_normal: float) -> float:
    """What the sensor reports for ``true_value`` given one standard normal draw.

    The reading is rounded to the nearest multiple of the resolution (none when it is 0).
    """
    value = true_value + p[BIAS] + p[NOISE_STD] * standard_normal
    if p[RESOLUTION] > 0.0:
        return p[RESOLUTION] * np.floor(value * p[INV_RESOLUTION] + 0.5)
    return value
