"""The composite motion controller of eq. (1), the inner loop of the cascade.

``u = Kpm e + Kim int e + Kdm e' + [sigma sign(x') - delta |sign(x')|] + k_s sat(E^T P B / phi)``

with ``e = x_ref - x``. The PID gains and ``P`` come from the LQR of
:mod:`headmotion.control.tuning`. The velocity ``x'`` for the friction compensation is the
backward difference of the encoder reading, low-pass filtered. The command is limited to the
stage's range, with conditional-integration anti-windup on the PID integral.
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
from headmotion.control import friction
from headmotion.control.pid import (
    derivative_coefficients,
    filtered_derivative,
    limit_with_antiwindup,
    tustin_integral,
)
from headmotion.control.tuning import PidGains, motion_gains
from headmotion.layout import packed, span
from headmotion.plant.stage import StageModel


class MotionParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    kp: int = 1  # V/mm
    ki: int = 1  # V/(mm s)
    kd: int = 1  # V s/mm
    rate_a: int = 1  # unit-gain derivative filter coefficients
    rate_b: int = 1
    ts: int = 1  # s
    command_limit: int = 1  # V
    velocity_pole: int = 1  # pole of the velocity estimate's low-pass, per sample
    inverse_ts: int = 1  # 1 / Ts: the velocity estimate multiplies, never divides
    friction: int = friction.N_PARAMS


class MotionState(NamedTuple):
    """State layout: field sizes."""

    integral: int = 1
    rate: int = 1  # filtered de/dt
    previous_error: int = 1
    previous_position: int = 1  # mm
    velocity: int = 1  # mm/s
    friction: int = friction.N_STATE


PARAMS, N_PARAMS = packed(MotionParams)
STATE, N_STATE = packed(MotionState)


@dataclass(frozen=True)
class MotionController:
    """The composite motion controller (PID + Coulomb compensation + adaptive sliding mode).

    Build it with :meth:`from_config`; :meth:`step` runs one sample.
    """

    gains: PidGains
    ts: float
    derivative_filter_s: float
    command_limit: float
    velocity_filter_s: float
    friction_compensation: bool
    sigma: float
    delta: float
    sign_band: float
    sliding_mode: bool
    adaptive_gain: float
    boundary_layer: float
    switching_gain_initial: float
    switching_gain_max: float
    projection_width: float

    @classmethod
    def from_config(cls, config: Config) -> MotionController:
        """The motion controller of ``config``, with LQR gains from its stage model.

        Parameters
        ----------
        config
            The configuration (``[motion_controller]``, the stage, the control period).

        Returns
        -------
        MotionController
            The controller.
        """
        motion = config.motion_controller
        return cls(
            gains=motion_gains(config),
            ts=config.simulation.control_period_s,
            derivative_filter_s=motion.derivative_filter_s,
            command_limit=config.stage.command_limit_v,
            velocity_filter_s=motion.velocity_filter_s,
            friction_compensation=motion.friction_compensation,
            sigma=motion.sigma_v,
            delta=motion.delta_v,
            sign_band=motion.sign_band_mm_s,
            sliding_mode=motion.sliding_mode,
            adaptive_gain=motion.adaptive_gain,
            boundary_layer=motion.boundary_layer_v,
            switching_gain_initial=motion.switching_gain_initial_v,
            switching_gain_max=motion.switching_gain_max_v,
            projection_width=motion.projection_width_v,
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`motion_step`.

        Returns
        -------
        numpy.ndarray
            :class:`MotionParams`.
        """
        p = np.zeros(N_PARAMS)
        rate_a, rate_b = derivative_coefficients(1.0, self.derivative_filter_s, self.ts)
        p[PARAMS.kp], p[PARAMS.ki], p[PARAMS.kd] = self.gains.kp, self.gains.ki, self.gains.kd
        p[PARAMS.rate_a], p[PARAMS.rate_b], p[PARAMS.ts] = rate_a, rate_b, self.ts
        p[PARAMS.inverse_ts] = 1.0 / self.ts
        p[PARAMS.command_limit] = self.command_limit
        p[PARAMS.velocity_pole] = (
            math.exp(-self.ts / self.velocity_filter_s) if self.velocity_filter_s else 0.0
        )
        f = p[span(MotionParams, "friction")]
        F = friction.PARAMS
        f[F.coulomb_enabled] = float(self.friction_compensation)
        f[F.sigma] = self.sigma
        f[F.delta] = self.delta
        f[F.inverse_sign_band] = 1.0 / self.sign_band
        f[F.sliding_enabled] = float(self.sliding_mode)
        f[F.rho] = self.adaptive_gain
        f[F.boundary] = self.boundary_layer
        f[F.inverse_boundary] = 1.0 / self.boundary_layer
        f[F.k_max] = self.switching_gain_max
        f[F.projection_width] = self.projection_width
        f[F.weight_integral : F.weight_rate + 1] = self.gains.sliding_weights
        f[F.ts] = self.ts
        return p

    def initial_state(self, position: float) -> NDArray[np.float64]:
        """At rest at ``position`` with zero error.

        Parameters
        ----------
        position
            The stage position, mm.

        Returns
        -------
        numpy.ndarray
            :class:`MotionState`.
        """
        state = np.zeros(N_STATE)
        state[STATE.previous_position] = position
        state[STATE.friction + friction.STATE.k_hat] = self.switching_gain_initial
        return state

    @cached_property
    def packed(self) -> NDArray[np.float64]:
        """:meth:`params`, built once: the block is immutable, so :meth:`step` reuses it."""
        return self.params()

    def step(self, state: NDArray[np.float64], reference: float, position: float) -> float:
        """One sample: the stage command in V; advances ``state`` in place.

        Parameters
        ----------
        state
            From :meth:`initial_state`.
        reference, position
            The position reference and the encoder reading, mm.

        Returns
        -------
        float
            The command, V.
        """
        return float(motion_step(self.packed, state, reference, position))

    def pid_transfer_function(self) -> ct.TransferFunction:
        """The linear part C_m(s) = Kpm + Kim/s + Kdm s of eq. (3).

        Returns
        -------
        control.TransferFunction
            C_m(s), with the derivative filtered as the controller filters it.
        """
        s = ct.tf("s")
        if self.derivative_filter_s > 0.0:
            derivative = self.gains.kd * s / (self.derivative_filter_s * s + 1.0)
        else:
            derivative = self.gains.kd * s
        return self.gains.kp + self.gains.ki / s + derivative


def closed_motion_loop(
    controller: ct.TransferFunction, stage: ct.TransferFunction
) -> ct.TransferFunction:
    """G_m = C_m P_m / (1 + C_m P_m), eq. (2): the one construction of the motion loop.

    Parameters
    ----------
    controller
        C_m(s) (:meth:`MotionController.pid_transfer_function`).
    stage
        P_m(s) (:meth:`~headmotion.plant.stage.StageModel.transfer_function`).

    Returns
    -------
    control.TransferFunction
        G_m(s).
    """
    open_loop = ct.minreal(controller * stage, verbose=False)
    closed: ct.TransferFunction = ct.feedback(open_loop, 1)
    return closed


def motion_loop(config: Config) -> ct.TransferFunction:
    """G_m of ``config``, from the blocks' own transfer functions.

    Parameters
    ----------
    config
        The configuration (stage and motion controller).

    Returns
    -------
    control.TransferFunction
        G_m(s), mm/mm.
    """
    return closed_motion_loop(
        MotionController.from_config(config).pid_transfer_function(),
        StageModel.from_config(config).transfer_function(),
    )


@njit(cache=True, inline="always", error_model="numpy")
def motion_step(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    reference: float,
    position: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """One sample of the composite motion controller: the stage command in V.

    Parameters
    ----------
    p, state
        Vectors holding the block's parameters (:class:`MotionParams`) and state
        (:class:`MotionState`); ``state`` is advanced in place.
    reference, position
        The position reference and the encoder reading, mm.
    p_at, s_at
        Where the block lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The limited command, V.
    """
    P, S = PARAMS, STATE
    error = reference - position
    integral = tustin_integral(
        state[s_at + S.integral], error, state[s_at + S.previous_error], p[p_at + P.ts]
    )
    rate = filtered_derivative(
        p[p_at + P.rate_a],
        p[p_at + P.rate_b],
        state[s_at + S.rate],
        error,
        state[s_at + S.previous_error],
    )
    raw_velocity = (position - state[s_at + S.previous_position]) * p[p_at + P.inverse_ts]
    velocity = (
        p[p_at + P.velocity_pole] * state[s_at + S.velocity]
        + (1.0 - p[p_at + P.velocity_pole]) * raw_velocity
    )
    command = p[p_at + P.kp] * error + p[p_at + P.ki] * integral + p[p_at + P.kd] * rate
    command += friction.coulomb_compensation(p, velocity, p_at + P.friction)
    command += friction.sliding_mode_step(
        p, state, integral, error, rate, p_at + P.friction, s_at + S.friction
    )
    command, integral = limit_with_antiwindup(
        command,
        p[p_at + P.ki],
        state[s_at + S.integral],
        integral,
        -p[p_at + P.command_limit],
        p[p_at + P.command_limit],
    )
    state[s_at + S.integral] = integral
    state[s_at + S.rate] = rate
    state[s_at + S.previous_error] = error
    state[s_at + S.previous_position] = position
    state[s_at + S.velocity] = velocity
    return command
