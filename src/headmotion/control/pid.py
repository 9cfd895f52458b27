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

import control as ct
import numpy as np
from numba import njit
from numpy.typing import NDArray

# parameter layout
KP = 0
KI = 1
KD = 2
DERIV_A = 3
DERIV_B = 4
TS = 5
OUT_MIN = 6
OUT_MAX = 7
N_PARAMS = 8

# state layout
INTEGRAL = 0  # integral of the error (not multiplied by Ki)
DERIVATIVE = 1  # filtered derivative term, already multiplied by Kd
PREV_ERROR = 2
N_STATE = 3


def derivative_coefficients(kd: float, tf: float, ts: float) -> tuple[float, float]:
    """Coefficients ``(a, b)`` of the discrete derivative ``y[k] = a y[k-1] + b (e[k]-e[k-1])``."""
    if tf > 0.0:
        return (2.0 * tf - ts) / (2.0 * tf + ts), 2.0 * kd / (2.0 * tf + ts)
    return 0.0, kd / ts


@njit(cache=True, inline="always", error_model="numpy")
def tustin_integral(integral: float, error: float, prev_error: float, ts: float) -> float:
    """The trapezoidal update of the error integral."""
    return integral + 0.5 * ts * (error + prev_error)


@njit(cache=True, inline="always", error_model="numpy")
def filtered_derivative(a: float, b: float, prev: float, error: float, prev_error: float) -> float:
    """The discrete filtered derivative term."""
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

    Returns the limited output and the integral to keep.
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

    ``p_at`` and ``s_at`` locate the block inside larger parameter and state vectors.
    """
    integral = tustin_integral(
        state[s_at + INTEGRAL], error, state[s_at + PREV_ERROR], p[p_at + TS]
    )
    derivative = filtered_derivative(
        p[p_at + DERIV_A],
        p[p_at + DERIV_B],
        state[s_at + DERIVATIVE],
        error,
        state[s_at + PREV_ERROR],
    )
    output = feedforward + p[p_at + KP] * error + p[p_at + KI] * integral + derivative
    output, integral = limit_with_antiwindup(
        output, p[p_at + KI], state[s_at + INTEGRAL], integral, p[p_at + OUT_MIN], p[p_at + OUT_MAX]
    )
    state[s_at + INTEGRAL] = integral
    state[s_at + DERIVATIVE] = derivative
    state[s_at + PREV_ERROR] = error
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
        """The packed parameter vector read by :func:`pid_step`."""
        a, b = derivative_coefficients(self.kd, self.tf, self.ts)
        return np.array([self.kp, self.ki, self.kd, a, b, self.ts, self.out_min, self.out_max])

    def initial_state(self, output: float = 0.0, error: float = 0.0) -> NDArray[np.float64]:
        """A state in equilibrium: constant ``error`` and integral output ``output``.

        With a constant error the derivative is zero and the integral carries the output.
        """
        state = np.zeros(N_STATE)
        if self.ki != 0.0:
            state[INTEGRAL] = (output - self.kp * error) / self.ki
        state[PREV_ERROR] = error
        return state

    @cached_property
    def packed(self) -> NDArray[np.float64]:
        """:meth:`params`, built once: the block is immutable, so :meth:`step` reuses it."""
        return self.params()

    def step(self, state: NDArray[np.float64], error: float, feedforward: float = 0.0) -> float:
        """One sample: returns the output and advances ``state`` in place."""
        return float(pid_step(self.packed, state, error, feedforward))

    def transfer_function(self) -> ct.TransferFunction:
        """The continuous controller C(s)."""
        s = ct.tf("s")
        derivative = self.kd * s / (self.tf * s + 1.0) if self.tf > 0.0 else self.kd * s
        return ct.minreal(self.kp + self.ki / s + derivative, verbose=False)
