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

# parameter layout
KP = 0
KI = 1
KD = 2
RATE_A = 3  # unit-gain derivative filter coefficients
RATE_B = 4
TS = 5
INV_TS = 8  # 1 / Ts: the velocity estimate multiplies, never divides
U_LIMIT = 6
VELOCITY_A = 7  # velocity-estimate low-pass pole
FRICTION = 9
N_PARAMS = FRICTION + friction.N_PARAMS

# state layout
INTEGRAL = 0
RATE = 1  # filtered de/dt
PREV_ERROR = 2
PREV_POSITION = 3
VELOCITY = 4
FRICTION_STATE = 5
N_STATE = FRICTION_STATE + friction.N_STATE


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
        """The motion controller of ``config``, with LQR gains from its stage model."""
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
        """The packed parameter vector read by :func:`motion_step`."""
        p = np.zeros(N_PARAMS)
        rate_a, rate_b = derivative_coefficients(1.0, self.derivative_filter_s, self.ts)
        p[KP], p[KI], p[KD] = self.gains.kp, self.gains.ki, self.gains.kd
        p[RATE_A], p[RATE_B], p[TS] = rate_a, rate_b, self.ts
        p[INV_TS] = 1.0 / self.ts
        p[U_LIMIT] = self.command_limit
        p[VELOCITY_A] = (
            math.exp(-self.ts / self.velocity_filter_s) if self.velocity_filter_s else 0.0
        )
        f = p[FRICTION:]
        f[friction.FC_ENABLED] = float(self.friction_compensation)
        f[friction.SIGMA] = self.sigma
        f[friction.DELTA] = self.delta
        f[friction.INV_SIGN_BAND] = 1.0 / self.sign_band
        f[friction.SMC_ENABLED] = float(self.sliding_mode)
        f[friction.RHO] = self.adaptive_gain
        f[friction.BOUNDARY] = self.boundary_layer
        f[friction.INV_BOUNDARY] = 1.0 / self.boundary_layer
        f[friction.K_MAX] = self.switching_gain_max
        f[friction.PROJ_WIDTH] = self.projection_width
        f[friction.W_INTEGRAL : friction.W_RATE + 1] = self.gains.sliding_weights
        f[friction.TS] = self.ts
        return p

    def initial_state(self, position: float) -> NDArray[np.float64]:
        """At rest at ``position`` with zero error."""
        state = np.zeros(N_STATE)
        state[PREV_POSITION] = position
        state[FRICTION_STATE + friction.K_HAT] = self.switching_gain_initial
        return state

    @cached_property
    def packed(self) -> NDArray[np.float64]:
        """:meth:`params`, built once: the block is immutable, so :meth:`step` reuses it."""
        return self.params()

    def step(self, state: NDArray[np.float64], reference: float, position: float) -> float:
        """One sample: the stage command in V; advances ``state`` in place."""
        return float(motion_step(self.packed, state, reference, position))

    def pid_transfer_function(self) -> ct.TransferFunction:
        """The linear part C_m(s) = Kpm + Kim/s + Kdm s of eq. (3)."""
        s = ct.tf("s")
        if self.derivative_filter_s > 0.0:
            derivative = self.gains.kd * s / (self.derivative_filter_s * s + 1.0)
        else:
            derivative = self.gains.kd * s
        return self.gains.kp + self.gains.ki / s + derivative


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

    ``p_at`` and ``s_at`` locate the block inside larger parameter and state vectors.
    """
    error = reference - position
    integral = tustin_integral(
        state[s_at + INTEGRAL], error, state[s_at + PREV_ERROR], p[p_at + TS]
    )
    rate = filtered_derivative(
        p[p_at + RATE_A], p[p_at + RATE_B], state[s_at + RATE], error, state[s_at + PREV_ERROR]
    )
    raw_velocity = (position - state[s_at + PREV_POSITION]) * p[p_at + INV_TS]
    velocity = (
        p[p_at + VELOCITY_A] * state[s_at + VELOCITY] + (1.0 - p[p_at + VELOCITY_A]) * raw_velocity
    )
    command = p[p_at + KP] * error + p[p_at + KI] * integral + p[p_at + KD] * rate
    command += friction.coulomb_compensation(p, velocity, p_at + FRICTION)
    command += friction.sliding_mode_step(
        p, state, integral, error, rate, p_at + FRICTION, s_at + FRICTION_STATE
    )
    command, integral = limit_with_antiwindup(
        command,
        p[p_at + KI],
        state[s_at + INTEGRAL],
        integral,
        -p[p_at + U_LIMIT],
        p[p_at + U_LIMIT],
    )
    state[s_at + INTEGRAL] = integral
    state[s_at + RATE] = rate
    state[s_at + PREV_ERROR] = error
    state[s_at + PREV_POSITION] = position
    state[s_at + VELOCITY] = velocity
    return command
