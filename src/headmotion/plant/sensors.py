"""The force sensor and the stage encoder: bias, white noise and quantisation.

Both sensors share one model, ``reading = quantise(true + bias + std * n)`` with ``n`` a standard
normal draw supplied by the caller (the simulator's reproducible noise stream), so the sensor
itself holds no random state and the same function serves a batch of scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.layout import packed


class SensorParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    noise_std: int = 1
    resolution: int = 1  # 0: no quantisation
    bias: int = 1
    inverse_resolution: int = 1  # 0 when there is no quantisation


PARAMS, N_PARAMS = packed(SensorParams)


@dataclass(frozen=True)
class SensorModel:
    """A sensor with a constant bias, white noise and a quantisation step (0 = none)."""

    noise_std: float = 0.0
    resolution: float = 0.0
    bias: float = 0.0

    @classmethod
    def force_sensor(cls, config: Config) -> SensorModel:
        """The force sensor of ``config``, in N.

        Parameters
        ----------
        config
            The configuration (``[force_sensor]``).

        Returns
        -------
        SensorModel
            The sensor.
        """
        sensor = config.force_sensor
        return cls(sensor.noise_std_n, sensor.resolution_n, sensor.bias_n)

    @classmethod
    def second_force_sensor(cls, config: Config) -> SensorModel:
        """The second, diverse force channel of ``config``, in N (``[safety]``).

        Parameters
        ----------
        config
            The configuration.

        Returns
        -------
        SensorModel
            The channel, without bias (zeroed in hardware).
        """
        safety = config.safety
        return cls(safety.second_sensor_noise_n, safety.second_sensor_resolution_n, 0.0)

    @classmethod
    def encoder(cls, config: Config) -> SensorModel:
        """The stage encoder of ``config``, in mm.

        Parameters
        ----------
        config
            The configuration (``[encoder]``).

        Returns
        -------
        SensorModel
            The encoder, without bias.
        """
        return cls(config.encoder.noise_std_mm, config.encoder.resolution_mm, 0.0)

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`sensor_reading`.

        Returns
        -------
        numpy.ndarray
            :class:`SensorParams`.
        """
        p = np.zeros(N_PARAMS)
        p[PARAMS.noise_std] = self.noise_std
        p[PARAMS.resolution] = self.resolution
        p[PARAMS.bias] = self.bias
        p[PARAMS.inverse_resolution] = 1.0 / self.resolution if self.resolution > 0.0 else 0.0
        return p


@njit(cache=True, inline="always", error_model="numpy")
def sensor_reading(
    p: NDArray[np.float64], true_value: float, standard_normal: float, p_at: int = 0
) -> float:
    """What the sensor reports for ``true_value`` given one standard normal draw.

    The reading is rounded to the nearest multiple of the resolution (none when it is 0).

    Parameters
    ----------
    p
        A vector holding the sensor's parameters (:class:`SensorParams`).
    true_value
        What the sensor measures.
    standard_normal
        One draw of the noise stream.
    p_at
        Where the sensor lies in ``p``.

    Returns
    -------
    float
        The reading.
    """
    value = true_value + p[p_at + PARAMS.bias] + p[p_at + PARAMS.noise_std] * standard_normal
    resolution = p[p_at + PARAMS.resolution]
    if resolution > 0.0:
        return resolution * np.floor(value * p[p_at + PARAMS.inverse_resolution] + 0.5)
    return value
