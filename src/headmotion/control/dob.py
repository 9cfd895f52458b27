"""The Q-filter of eq. (10) and the disturbance observer of eq. (9).

``D_l_hat = Q(s) X(s) - Q(s) P_fn^-1(s) F(s)``

P_fn^-1 is improper (relative degree -1), so the observer is built as two proper filters, Q and
Q P_fn^-1 (relative degree 1 for the second-order Q), each discretised once from its continuous
form (Tustin by default) and run at the control rate as a direct-form-II-transposed filter
(the form ``scipy.signal.lfilter`` uses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import control as ct
import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.layout import packed
from headmotion.lti import (
    N_FILTER_PARAMS,
    N_FILTER_STATE,
    DigitalFilter,
    Method,
    StateSpace,
    filter_step,
)


class DobParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    q_filter: int = N_FILTER_PARAMS  # Q, on the position
    q_inverse: int = N_FILTER_PARAMS  # Q P_fn^-1, on the force


class DobState(NamedTuple):
    """State layout: field sizes."""

    q_filter: int = N_FILTER_STATE
    q_inverse: int = N_FILTER_STATE


PARAMS, N_PARAMS = packed(DobParams)
STATE, N_STATE = packed(DobState)


@dataclass(frozen=True)
class QFilter:
    """The second-order low-pass ``Q(s) = 1 / (s^2/wn^2 + s/(q wn) + 1)``.

    Parameters
    ----------
    natural_frequency_hz
        f_n, with ``wn = 2 pi f_n``.
    quality_factor
        q; q = 1/sqrt(2) makes Q a Butterworth filter whose -3 dB cutoff equals f_n.
    """

    natural_frequency_hz: float
    quality_factor: float

    @property
    def omega_n(self) -> float:
        """wn in rad/s."""
        return 2.0 * math.pi * self.natural_frequency_hz

    @property
    def numerator(self) -> list[float]:
        """Numerator coefficients of Q(s)."""
        return [1.0]

    @property
    def denominator(self) -> list[float]:
        """Denominator coefficients of Q(s), highest power first."""
        wn, q = self.omega_n, self.quality_factor
        return [1.0 / wn**2, 1.0 / (q * wn), 1.0]

    def cutoff_hz(self) -> float:
        """The true -3 dB frequency f_c of Q.

        With ``r = f/f_n``, ``|Q|^2 = 1/((1 - r^2)^2 + r^2/q^2) = 1/2`` gives
        ``r^2 = (c + sqrt(c^2 + 4))/2`` with ``c = 2 - 1/q^2``; f_c = f_n only at q = 1/sqrt(2).

        Returns
        -------
        float
            f_c, Hz.
        """
        c = 2.0 - 1.0 / self.quality_factor**2
        return self.natural_frequency_hz * math.sqrt(0.5 * (c + math.sqrt(c * c + 4.0)))

    def transfer_function(self) -> ct.TransferFunction:
        """Q(s) as a python-control transfer function.

        Returns
        -------
        control.TransferFunction
            Q(s).
        """
        return ct.tf(self.numerator, self.denominator)


@dataclass(frozen=True)
class DisturbanceObserver:
    """The DOB of eq. (9): estimates the lumped disturbance from the stage position and force.

    Parameters
    ----------
    q_filter
        The Q-filter.
    nominal_numerator, nominal_denominator
        P_fn(s) in N/mm.
    ts
        Sample time in s.
    method
        Discretisation of Q and Q P_fn^-1.
    """

    q_filter: QFilter
    nominal_numerator: tuple[float, ...]
    nominal_denominator: tuple[float, ...]
    ts: float
    method: Method = "tustin"

    @classmethod
    def from_config(cls, config: Config) -> DisturbanceObserver:
        """The DOB of ``config``.

        Parameters
        ----------
        config
            The configuration (``[dob]``, the nominal membrane, the control period).

        Returns
        -------
        DisturbanceObserver
            The observer.
        """
        return cls(
            QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor),
            tuple(config.membrane.nominal_numerator),
            tuple(config.membrane.nominal_denominator),
            config.simulation.control_period_s,
            config.dob.discretization,
        )

    def q_inverse_coefficients(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of Q(s) P_fn^-1(s).

        Returns
        -------
        numerator, denominator
            Highest power first.
        """
        num = np.polymul(self.q_filter.numerator, self.nominal_denominator)
        den = np.polymul(self.q_filter.denominator, self.nominal_numerator)
        return num.tolist(), den.tolist()

    def q_filter_discrete(self) -> StateSpace:
        """Q at the control rate.

        Returns
        -------
        StateSpace
            The discrete Q.
        """
        return StateSpace.from_tf(self.q_filter.numerator, self.q_filter.denominator).discretize(
            self.ts, self.method
        )

    def q_inverse_discrete(self) -> StateSpace:
        """Q P_fn^-1 at the control rate.

        Returns
        -------
        StateSpace
            The discrete Q P_fn^-1.
        """
        num, den = self.q_inverse_coefficients()
        return StateSpace.from_tf(num, den).discretize(self.ts, self.method)

    def filters(self) -> tuple[DigitalFilter, DigitalFilter]:
        """The difference equations of Q and Q P_fn^-1.

        Returns
        -------
        q_filter, q_inverse
            The digital filters.
        """
        return (
            DigitalFilter.from_state_space(self.q_filter_discrete()),
            DigitalFilter.from_state_space(self.q_inverse_discrete()),
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`dob_step`.

        Returns
        -------
        numpy.ndarray
            :class:`DobParams`.
        """
        q_filter, q_inverse = self.filters()
        return np.concatenate([q_filter.packed(), q_inverse.packed()])

    def initial_state(self, position: float, force: float) -> NDArray[np.float64]:
        """Both filters in equilibrium with constant position (mm) and force (N) inputs.

        Parameters
        ----------
        position, force
            The constant inputs, mm and N.

        Returns
        -------
        numpy.ndarray
            :class:`DobState`.
        """
        q_filter, q_inverse = self.filters()
        return np.concatenate([q_filter.steady_state(position), q_inverse.steady_state(force)])

    def steady_estimate(self, position: float, force: float) -> float:
        """The estimate for constant inputs: ``x - F / P_fn(0)``.

        Parameters
        ----------
        position, force
            The constant inputs, mm and N.

        Returns
        -------
        float
            The estimate, mm.
        """
        return position - force * self.nominal_denominator[-1] / self.nominal_numerator[-1]

    def transfer_functions(self) -> tuple[ct.TransferFunction, ct.TransferFunction]:
        """Q and Q P_fn^-1 as python-control transfer functions (the estimator's E_x, E_F).

        Returns
        -------
        q_filter, q_inverse
            Q(s) and Q(s) P_fn^-1(s).
        """
        num, den = self.q_inverse_coefficients()
        return self.q_filter.transfer_function(), ct.tf(num, den)

    @cached_property
    def packed(self) -> NDArray[np.float64]:
        """:meth:`params`, built once: the block is immutable, so :meth:`step` reuses it."""
        return self.params()

    def step(self, state: NDArray[np.float64], position: float, force: float) -> float:
        """One sample: the estimate in mm; advances ``state`` in place.

        Parameters
        ----------
        state
            From :meth:`initial_state`.
        position, force
            The encoder (mm) and force (N) readings.

        Returns
        -------
        float
            The estimate d_hat, mm.
        """
        return float(dob_step(self.packed, state, position, force))


@njit(cache=True, inline="always", error_model="numpy")
def dob_step(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    position: float,
    force: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """One sample of the DOB: ``Q x - Q P_fn^-1 F`` in mm.

    Parameters
    ----------
    p, state
        Vectors holding the block's parameters (:class:`DobParams`) and state
        (:class:`DobState`); ``state`` is advanced in place.
    position, force
        The encoder (mm) and force (N) readings.
    p_at, s_at
        Where the block lies inside larger parameter and state vectors (the cascade's):
        offsets instead of array views keep the per-sample path free of reference counting.

    Returns
    -------
    float
        The estimate d_hat, mm.
    """
    filtered_position = filter_step(
        p, state, position, p_at + PARAMS.q_filter, s_at + STATE.q_filter
    )
    filtered_force = filter_step(p, state, force, p_at + PARAMS.q_inverse, s_at + STATE.q_inverse)
    return filtered_position - filtered_force
