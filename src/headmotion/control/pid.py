"""Discrete PID and PIDF controllers with conditional-integration anti-windup.

The continuous controller is ``C(s) = Kp + Ki/s + Kd s/(Tf s + 1)`` (eq. (4) of the paper; eq.
(3) is the case Tf = 0). It is discretised term by term:

* the integral with the trapezoidal (Tustin) rule;
* the filtered derivative with Tustin, ``y[k] = a y[k-1] + b (e[k] - e[k-1])`` with
  ``a = (2Tf - Ts)/(2Tf + Ts)`` and ``b = 2Kd/(2Tf + Ts)``; for Tf = 0 a backward difference
  ``Kd (e[k] - e[k-1])/Ts`` is used instead, since the Tustin image of a pure derivative has a
  pole at z = -1 and rings at the Nyquist frequency.

Anti-windup is conditional integration: when the output is limited and the new integral would
push it further past the limit, the integral is held. The helpers :func:`tustin_integral`,
:func:`filtered_derivative` and :func:`limit_with_antiwindup` are shared with the composite
motion controller.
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

from headmotion.layout import packed


class PidParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    kp: int = 1
    ki: int = 1
    derivative_a: int = 1  # pole of the discrete derivative filter
    derivative_b: int = 1  # its gain on the error difference (Kd folded in)
    ts: int = 1  # s
    out_min: int = 1
    out_max: int = 1


class PidState(NamedTuple):
    """State layout: field sizes."""

    integral: int = 1  # integral of the error (not multiplied by Ki)
    derivative: int = 1  # filtered derivative term, already multiplied by Kd
    previous_error: int = 1


PARAMS, N_PARAMS = packed(PidParams)
STATE, N_STATE = packed(PidState)


def derivative_coefficients(kd: float, tf: float, ts: float) -> tuple[float, float]:
    """Coefficients ``(a, b)`` of the discrete derivative ``y[k] = a y[k-1] + b (e[k]-e[k-1])``.

    Parameters
    ----------
    kd
        Derivative gain.
    tf
        Filter time constant, s (0: a backward difference).
    ts
        Sample time, s.

    Returns
    -------
    a, b
        The pole and the gain of the difference equation.
    """
    if tf > 0.0:
        return (2.0 * tf - ts) / (2.0 * tf + ts), 2.0 * kd / (2.0 * tf + ts)
    return 0.0, kd / ts


@njit(cache=True, inline="always", error_model="numpy")
def tustin_integral(integral: float, error: float, prev_error: float, ts: float) -> float:
    """The trapezoidal update of the error integral.

    Parameters
    ----------
    integral
        The integral so far.
    error, prev_error
        This sample's error and the previous one's.
    ts
        Sample time, s.

    Returns
    -------
    float
        The integral after this sample.
    """
    return integral + 0.5 * ts * (error + prev_error)


@njit(cache=True, inline="always", error_model="numpy")
def filtered_derivative(a: float, b: float, prev: float, error: float, prev_error: float) -> float:
    """The discrete filtered derivative term.

    Parameters
    ----------
    a, b
        Coefficients from :func:`derivative_coefficients`.
    prev
        The term's previous value.
    error, prev_error
        This sample's error and the previous one's.

    Returns
    -------
    float
        The term's new value.
    """
    return a * prev + b * (error - prev_error)


@njit(cache=True, inline="always", error_model="numpy")
def limit_with_antiwindup(
    output: float,
    ki: float,
    integral_old: float,
    integral_new: float,
    low: float,
    high: float,
) -> tuple[float, float]:
    """Apply the output limits and hold the integral when it would wind further.

    Parameters
    ----------
    output
        The unlimited output.
    ki
        The integral gain.
    integral_old, integral_new
        The integral before and after this sample's update.
    low, high
        The output limits.

    Returns
    -------
    output, integral
        The limited output and the integral to keep.
    """
    growth = ki * (integral_new - integral_old)
    if output > high:
        if growth > 0.0:
            output -= growth
            integral_new = integral_old
        output = min(output, high)
    elif output < low:
        if growth < 0.0:
            output -= growth
            integral_new = integral_old
        output = max(output, low)
    return output, integral_new


@njit(cache=True, inline="always", error_model="numpy")
def pid_step(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    error: float,
    feedforward: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """One sample of the PID(F): returns the limited ``feedforward + C(z) error``.

    Parameters
    ----------
    p, state
        Vectors holding the block's parameters (:class:`PidParams`) and state
        (:class:`PidState`); ``state`` is advanced in place.
    error
        This sample's error.
    feedforward
        Added to the output before the limits.
    p_at, s_at
        Where the block lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The limited output.
    """
    integral = tustin_integral(
        state[s_at + STATE.integral], error, state[s_at + STATE.previous_error], p[p_at + PARAMS.ts]
    )
    derivative = filtered_derivative(
        p[p_at + PARAMS.derivative_a],
        p[p_at + PARAMS.derivative_b],
        state[s_at + STATE.derivative],
        error,
        state[s_at + STATE.previous_error],
    )
    output = feedforward + p[p_at + PARAMS.kp] * error + p[p_at + PARAMS.ki] * integral + derivative
    output, integral = limit_with_antiwindup(
        output,
        p[p_at + PARAMS.ki],
        state[s_at + STATE.integral],
        integral,
        p[p_at + PARAMS.out_min],
        p[p_at + PARAMS.out_max],
    )
    state[s_at + STATE.integral] = integral
    state[s_at + STATE.derivative] = derivative
    state[s_at + STATE.previous_error] = error
    return output


@dataclass(frozen=True)
class PIDF:
    """A PID with a first-order filter on the derivative, ``Kp + Ki/s + Kd s/(Tf s + 1)``.

    Parameters
    ----------
    kp, ki, kd
        Gains. For the force controller of eq. (4) these are mm/N, mm/(N s) and mm s/N.
    tf
        Derivative filter time constant in s (0 = pure derivative, backward difference).
    ts
        Sample time in s.
    out_min, out_max
        Output limits; the integral is held while they are active.

    Examples
    --------
    >>> force_controller = PIDF(kp=0.58, ki=6.72, kd=0.00724, tf=0.0171, ts=0.001)
    >>> state = force_controller.initial_state()
    >>> round(force_controller.step(state, 0.01), 6)
    0.010104
    """

    kp: float
    ki: float
    kd: float
    tf: float
    ts: float
    out_min: float = -math.inf
    out_max: float = math.inf

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`pid_step`.

        Returns
        -------
        numpy.ndarray
            :class:`PidParams`.
        """
        a, b = derivative_coefficients(self.kd, self.tf, self.ts)
        p = np.zeros(N_PARAMS)
        p[PARAMS.kp], p[PARAMS.ki] = self.kp, self.ki
        p[PARAMS.derivative_a], p[PARAMS.derivative_b], p[PARAMS.ts] = a, b, self.ts
        p[PARAMS.out_min], p[PARAMS.out_max] = self.out_min, self.out_max
        return p

    def initial_state(self, output: float = 0.0, error: float = 0.0) -> NDArray[np.float64]:
        """A state in equilibrium: constant ``error`` and integral output ``output``.

        With a constant error the derivative is zero and the integral carries the output.

        Parameters
        ----------
        output
            The output the integral carries.
        error
            The constant error.

        Returns
        -------
        numpy.ndarray
            :class:`PidState`.
        """
        state = np.zeros(N_STATE)
        if self.ki != 0.0:
            state[STATE.integral] = (output - self.kp * error) / self.ki
        state[STATE.previous_error] = error
        return state

    @cached_property
    def packed(self) -> NDArray[np.float64]:
        """:meth:`params`, built once: the block is immutable, so :meth:`step` reuses it."""
        return self.params()

    def step(self, state: NDArray[np.float64], error: float, feedforward: float = 0.0) -> float:
        """One sample: returns the output and advances ``state`` in place.

        Parameters
        ----------
        state
            From :meth:`initial_state`.
        error
            This sample's error.
        feedforward
            Added to the output before the limits.

        Returns
        -------
        float
            The limited output.
        """
        return float(pid_step(self.packed, state, error, feedforward))

    def transfer_function(self) -> ct.TransferFunction:
        """The continuous controller C(s), as the loop analysis composes it.

        Returns
        -------
        control.TransferFunction
            ``Kp + Ki/s + Kd s/(Tf s + 1)``.
        """
        s = ct.tf("s")
        derivative = self.kd * s / (self.tf * s + 1.0) if self.tf > 0.0 else self.kd * s
        transfer_function: ct.TransferFunction = self.kp + self.ki / s + derivative
        return transfer_function
