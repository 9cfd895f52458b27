"""The cutter-retraction (CR) mechanism: a timed actuator that moves the cutter in the tube.

The cutter tip position is measured from the tube tip, positive toward the patient
(``[cutter]`` in the config): fully inside the holder (``home_mm``, the tube released), just
inside the tube (``in_tube_mm``, holding it) and out (``out_mm``, cutting the incision). The
mechanism moves toward its commanded target at ``speed_mm_s`` and stops at the ends of its
travel, ``[home_mm, out_mm]``; it reports its position every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.layout import packed


class CutterParams(NamedTuple):
    """Parameter layout: field sizes."""

    step: int = 1  # travel per control period, mm
    low: int = 1  # mm
    high: int = 1  # mm


class CutterState(NamedTuple):
    """State layout: field sizes."""

    position: int = 1  # the cutter tip from the tube tip, mm


PARAMS, N_PARAMS = packed(CutterParams)
STATE, N_STATE = packed(CutterState)


@dataclass(frozen=True)
class CutterModel:
    """The CR mechanism of ``[cutter]`` at the control period."""

    speed_mm_s: float
    low_mm: float
    high_mm: float
    control_period_s: float

    @classmethod
    def from_config(cls, config: Config) -> CutterModel:
        """The CR mechanism of ``config``.

        Parameters
        ----------
        config
            The configuration (``[cutter]`` and the control period).

        Returns
        -------
        CutterModel
            The mechanism.
        """
        cutter = config.cutter
        return cls(
            cutter.speed_mm_s, cutter.home_mm, cutter.out_mm, config.simulation.control_period_s
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`cutter_step`.

        Returns
        -------
        numpy.ndarray
            :class:`CutterParams`.
        """
        p = np.zeros(N_PARAMS)
        p[PARAMS.step] = self.speed_mm_s * self.control_period_s
        p[PARAMS.low] = self.low_mm
        p[PARAMS.high] = self.high_mm
        return p


@njit(cache=True, inline="always", error_model="numpy")
def cutter_step(
    p: NDArray[np.float64], s: NDArray[np.float64], target: float, p_at: int = 0, s_at: int = 0
) -> float:
    """Move one control period toward ``target``, within the travel.

    Parameters
    ----------
    p, s
        Vectors holding the mechanism's parameters (:class:`CutterParams`) and state
        (:class:`CutterState`); ``s`` is advanced in place.
    target
        The commanded position, mm.
    p_at, s_at
        Where the mechanism lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The position after the period, mm.
    """
    goal = min(max(target, p[p_at + PARAMS.low]), p[p_at + PARAMS.high])
    position = s[s_at + STATE.position]
    step = p[p_at + PARAMS.step]
    if position < goal:
        position = min(position + step, goal)
    else:
        position = max(position - step, goal)
    s[s_at + STATE.position] = position
    return position
