"""The USM stage: P_m(s) = b / (s (s + a)) mm/V with friction, command saturation and travel limits.

The stage is ``x' = v``, ``v' = -a v + b (u - f(v))``, where ``u`` is the command in volts and
``f`` the friction, expressed as the voltage that cancels it:

* asymmetric Coulomb friction (``coulomb_forward_v`` for ``v > 0``, ``coulomb_backward_v`` for
  ``v < 0``), with a Stribeck rise to the breakaway levels near ``v = 0``;
* viscous friction ``beta v``, folded into the linear part as an extra pole shift ``b beta``;
* stiction: a stage at rest stays at rest while the command lies inside the breakaway band,
  and a stage whose velocity reverses within a sub-step stops there (a Karnopp-style switch,
  which is stable at any step size, unlike a smoothed sign function).

Between friction events the linear part is integrated exactly for a command held over the
sub-step (zero-order hold), so accuracy does not depend on the stage pole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import control as ct
import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.layout import packed


class StageParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    gain: int = 1  # b, mm/(V s^2)
    coulomb_forward: int = 1  # V
    coulomb_backward: int = 1  # V
    static_forward: int = 1  # V
    static_backward: int = 1  # V
    inverse_stribeck_velocity: int = 1  # s/mm: the sub-step multiplies, never divides
    command_limit: int = 1  # V
    travel_min: int = 1  # mm
    travel_max: int = 1  # mm
    decay: int = 1  # exp(-a' h)
    g1: int = 1  # velocity gain per unit acceleration over one sub-step
    g2: int = 1  # position gain per unit acceleration over one sub-step
    has_friction: int = 1


class StageState(NamedTuple):
    """State layout: field sizes."""

    position: int = 1  # x, mm
    velocity: int = 1  # x', mm/s


PARAMS, N_PARAMS = packed(StageParams)
STATE, N_STATE = packed(StageState)


@dataclass(frozen=True)
class StageModel:
    """Parameters of the stage and their exact discretisation at the plant sub-step.

    Parameters
    ----------
    gain
        ``b`` of P_m(s) = b / (s (s + a)), mm/(V s^2).
    pole
        ``a``, rad/s.
    substep_s
        Plant integration step, s.
    """

    gain: float
    pole: float
    substep_s: float
    coulomb_forward: float = 0.0
    coulomb_backward: float = 0.0
    static_forward: float = 0.0
    static_backward: float = 0.0
    stribeck_velocity: float = 1.0
    viscous: float = 0.0
    command_limit: float = math.inf
    travel_min: float = -math.inf
    travel_max: float = math.inf

    @classmethod
    def from_config(cls, config: Config) -> StageModel:
        """The stage of ``config`` at its plant sub-step.

        Parameters
        ----------
        config
            The configuration (``[stage]`` and the plant sub-step).

        Returns
        -------
        StageModel
            The stage.
        """
        stage = config.stage
        return cls(
            gain=stage.gain_mm_per_v_s2,
            pole=stage.pole_rad_s,
            substep_s=config.simulation.control_period_s / config.simulation.plant_substeps,
            coulomb_forward=stage.coulomb_forward_v,
            coulomb_backward=stage.coulomb_backward_v,
            static_forward=stage.static_forward_v,
            static_backward=stage.static_backward_v,
            stribeck_velocity=stage.stribeck_velocity_mm_s,
            viscous=stage.viscous_v_s_per_mm,
            command_limit=stage.command_limit_v,
            travel_min=stage.travel_min_mm,
            travel_max=stage.travel_max_mm,
        )

    @property
    def effective_pole(self) -> float:
        """The stage pole including viscous friction, ``a + b beta``."""
        return self.pole + self.gain * self.viscous

    def transfer_function(self) -> ct.TransferFunction:
        """The linear stage ``P_m(s) = b / (s (s + a + b beta))``, mm/V (friction's linear part).

        Returns
        -------
        control.TransferFunction
            P_m(s), the model the loop analysis and the lead feed-forward's G_m are built on.
        """
        return ct.tf([self.gain], [1.0, self.effective_pole, 0.0])

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`stage_substep`.

        Returns
        -------
        numpy.ndarray
            :class:`StageParams`, with the exact sub-step discretisation.
        """
        h = self.substep_s
        a = self.effective_pole
        if a * h > 1e-9:
            decay = math.exp(-a * h)
            g1 = (1.0 - decay) / a
            g2 = (h - g1) / a
        else:  # a double integrator
            decay, g1, g2 = 1.0, h, 0.5 * h * h
        p = np.zeros(N_PARAMS)
        p[PARAMS.gain] = self.gain
        p[PARAMS.coulomb_forward] = self.coulomb_forward
        p[PARAMS.coulomb_backward] = self.coulomb_backward
        p[PARAMS.static_forward] = self.static_forward
        p[PARAMS.static_backward] = self.static_backward
        p[PARAMS.inverse_stribeck_velocity] = 1.0 / self.stribeck_velocity
        p[PARAMS.command_limit] = self.command_limit
        p[PARAMS.travel_min] = self.travel_min
        p[PARAMS.travel_max] = self.travel_max
        p[PARAMS.decay] = decay
        p[PARAMS.g1] = g1
        p[PARAMS.g2] = g2
        has_friction = max(
            self.coulomb_forward, self.coulomb_backward, self.static_forward, self.static_backward
        )
        p[PARAMS.has_friction] = 1.0 if has_friction > 0.0 else 0.0
        return p

    @staticmethod
    def initial_state(position: float) -> NDArray[np.float64]:
        """The stage at rest at ``position``.

        Parameters
        ----------
        position
            mm.

        Returns
        -------
        numpy.ndarray
            :class:`StageState`.
        """
        state = np.zeros(N_STATE)
        state[STATE.position] = position
        return state


@njit(cache=True, inline="always", error_model="numpy")
def friction_voltage(p: NDArray[np.float64], v: float, p_at: int = 0) -> float:
    """Sliding friction at velocity ``v != 0`` as the voltage that cancels it.

    Parameters
    ----------
    p
        A vector holding the stage's parameters (:class:`StageParams`).
    v
        The velocity, mm/s (not 0).
    p_at
        Where the stage lies in ``p``.

    Returns
    -------
    float
        The friction, V, signed like ``v``.
    """
    P = PARAMS
    ratio = v * p[p_at + P.inverse_stribeck_velocity]
    # beyond ~6 Stribeck velocities exp(-r^2) < 1e-17: below the rounding of the Coulomb level
    stribeck = math.exp(-ratio * ratio) if ratio * ratio < 40.0 else 0.0
    if v > 0.0:
        coulomb = p[p_at + P.coulomb_forward]
        return coulomb + (p[p_at + P.static_forward] - coulomb) * stribeck
    coulomb = p[p_at + P.coulomb_backward]
    return -(coulomb + (p[p_at + P.static_backward] - coulomb) * stribeck)


@njit(cache=True, inline="always", error_model="numpy")
def stage_substep(
    p: NDArray[np.float64], x: float, v: float, command: float, p_at: int = 0
) -> tuple[float, float]:
    """The stage position and velocity one plant sub-step later, with the command held.

    Parameters
    ----------
    p
        A vector holding the stage's parameters (:class:`StageParams`).
    x, v
        Position (mm) and velocity (mm/s) now.
    command
        The command held over the sub-step, V (limited here).
    p_at
        Where the stage lies in ``p``.

    Returns
    -------
    x, v
        Position and velocity one sub-step later.
    """
    P = PARAMS
    limit = p[p_at + P.command_limit]
    u = min(max(command, -limit), limit)
    has_friction = p[p_at + P.has_friction] != 0.0
    if has_friction:
        if v == 0.0:
            if -p[p_at + P.static_backward] <= u <= p[p_at + P.static_forward]:
                return x, 0.0  # stuck: friction balances the command
            friction = p[p_at + P.static_forward] if u > 0.0 else -p[p_at + P.static_backward]
        else:
            friction = friction_voltage(p, v, p_at)
        drive = p[p_at + P.gain] * (u - friction)
    else:
        drive = p[p_at + P.gain] * u
    g1 = p[p_at + P.g1]
    v_new = p[p_at + P.decay] * v + g1 * drive
    x_new = x + g1 * v + p[p_at + P.g2] * drive
    if has_friction and v * v_new < 0.0:
        v_new = 0.0  # the velocity reversed inside the sub-step: the stage sticks
    if x_new > p[p_at + P.travel_max]:
        return p[p_at + P.travel_max], 0.0
    if x_new < p[p_at + P.travel_min]:
        return p[p_at + P.travel_min], 0.0
    return x_new, v_new
