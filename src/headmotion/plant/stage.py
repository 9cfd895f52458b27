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

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config

# parameter layout
GAIN = 0
COULOMB_FWD = 1
COULOMB_BWD = 2
STATIC_FWD = 3
STATIC_BWD = 4
INV_STRIBECK_V = 5  # 1 / Stribeck velocity: the sub-step multiplies, never divides
U_LIMIT = 6
X_MIN = 7
X_MAX = 8
DECAY = 9  # exp(-a' h)
G1 = 10  # velocity gain per unit acceleration over one sub-step
G2 = 11  # position gain per unit acceleration over one sub-step
HAS_FRICTION = 12
N_PARAMS = 13

# state layout
X = 0
V = 1
N_STATE = 2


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
        """The stage of ``config`` at its plant sub-step."""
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

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`stage_substep`."""
        h = self.substep_s
        a = self.effective_pole
        if a * h > 1e-9:
            decay = math.exp(-a * h)
            g1 = (1.0 - decay) / a
            g2 = (h - g1) / a
        else:  # a double integrator
            decay, g1, g2 = 1.0, h, 0.5 * h * h
        p = np.zeros(N_PARAMS)
        p[GAIN] = self.gain
        p[COULOMB_FWD] = self.coulomb_forward
        p[COULOMB_BWD] = self.coulomb_backward
        p[STATIC_FWD] = self.static_forward
        p[STATIC_BWD] = self.static_backward
        p[INV_STRIBECK_V] = 1.0 / self.stribeck_velocity
        p[U_LIMIT] = self.command_limit
        p[X_MIN] = self.travel_min
        p[X_MAX] = self.travel_max
        p[DECAY] = decay
        p[G1] = g1
        p[G2] = g2
        has_friction = max(
            self.coulomb_forward, self.coulomb_backward, self.static_forward, self.static_backward
        )
        p[HAS_FRICTION] = 1.0 if has_friction > 0.0 else 0.0
        return p

    @staticmethod
    def initial_state(position: float) -> NDArray[np.float64]:
        """The stage at rest at ``position``."""
        state = np.zeros(N_STATE)
        state[X] = position
        return state


@njit(cache=True, inline="always", error_model="numpy")
def friction_voltage(p: NDArray[np.float64], v: float) -> float:
    """Sliding friction at velocity ``v != 0`` as the voltage that cancels it."""
    ratio = v * p[INV_STRIBECK_V]
    # beyond ~6 Stribeck velocities exp(-r^2) < 1e-17: below the rounding of the Coulomb level
    stribeck = math.exp(-ratio * ratio) if ratio * ratio < 40.0 else 0.0
    if v > 0.0:
        return p[COULOMB_FWD] + (p[STATIC_FWD] - p[COULOMB_FWD]) * stribeck
    return -(p[COULOMB_BWD] + (p[STATIC_BWD] - p[COULOMB_BWD]) * stribeck)


@njit(cache=True, inline="always", error_model="numpy")
def stage_substep(
    p: NDArray[np.float64], x: float, v: float, command: float
) -> tuple[float, float]:
    """The stage position and velocity one plant sub-step later, with the command held."""
    u = min(max(command, -p[U_LIMIT]), p[U_LIMIT])
    if p[HAS_FRICTION] != 0.0:
        if v == 0.0:
            if -p[STATIC_BWD] <= u <= p[STATIC_FWD]:
                return x, 0.0  # stuck: friction balances the command
            friction = p[STATIC_FWD] if u > 0.0 else -p[STATIC_BWD]
        else:
            friction = friction_voltage(p, v)
        drive = p[GAIN] * (u - friction)
    else:
        drive = p[GAIN] * u
    v_new = p[DECAY] * v + p[G1] * drive
    x_new = x + p[G1] * v + p[G2] * drive
    if p[HAS_FRICTION] != 0.0 and v * v_new < 0.0:
        v_new = 0.0  # the velocity reversed inside the sub-step: the stage sticks
    if x_new > p[X_MAX]:
        return p[X_MAX], 0.0
    if x_new < p[X_MIN]:
        return p[X_MIN], 0.0
    return x_new, v_new
