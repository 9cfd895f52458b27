"""LQR tuning of the motion PID from the stage model (the method of the paper's ref. [15]).

For the stage ``P_m(s) = b/(s (s + a))`` and a constant reference, the error ``e = r - x``
obeys ``e'' = -a e' - b u``. With the error state ``E = [int e, e, e']``::

    E' = A E + B u,   A = [[0, 1, 0], [0, 0, 1], [0, 0, -a]],   B = [0, 0, -b]^T

and the LQR law ``u = -K E`` that minimises ``int (E^T Q E + R u^2) dt`` is a PID on ``e`` with
``[Ki, Kp, Kd] = -K``. The Riccati solution ``P`` also defines the sliding variable
``E^T P b`` of the adaptive sliding-mode term in eq. (1), with ``b = [0, 0, b]^T``. (With this
``b``, ``E^T P b = R (Ki int e + Kp e + Kd e')``: the sliding variable is R times the PID output.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.errors import UserError


@dataclass(frozen=True)
class PidGains:
    """The motion PID gains, the Riccati solution and the sliding-variable weights.

    Attributes
    ----------
    kp, ki, kd
        V/mm, V/(mm s), V s/mm.
    riccati
        The 3x3 solution P of the algebraic Riccati equation.
    sliding_weights
        ``P b`` (3 entries): the sliding variable is ``E . sliding_weights``.
    """

    kp: float
    ki: float
    kd: float
    riccati: NDArray[np.float64]
    sliding_weights: NDArray[np.float64]


def error_dynamics(gain: float, pole: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A`` and ``B`` of the error dynamics for ``E = [int e, e, e']``.

    Parameters
    ----------
    gain, pole
        ``b`` (mm/(V s^2)) and ``a`` (rad/s) of the stage ``b/(s(s+a))``.

    Returns
    -------
    A, B
        The error dynamics' matrices.
    """
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -pole]])
    B = np.array([[0.0], [0.0], [-gain]])
    return A, B


def lqr_pid_gains(
    gain: float, pole: float, state_weights: list[float] | NDArray[np.float64], input_weight: float
) -> PidGains:
    """PID gains of the LQR for the stage ``b/(s(s+a))``.

    Parameters
    ----------
    gain, pole
        ``b`` (mm/(V s^2)) and ``a`` (rad/s) of the stage model.
    state_weights
        Diagonal of Q for ``[int e, e, e']``.
    input_weight
        R.

    Returns
    -------
    PidGains
        The gains, the Riccati solution and the sliding weights ``P B``.

    Raises
    ------
    UserError
        When the LQR has no stabilising solution.

    Examples
    --------
    >>> g = lqr_pid_gains(2000.0, 500.0, [25600.0, 1529.0, 0.019073], 1.0)
    >>> round(g.kp, 4), round(g.ki, 4), round(g.kd, 4)
    (40.5069, 160.0, 0.0994)
    """
    A, B = error_dynamics(gain, pole)
    Q = np.diag(np.asarray(state_weights, dtype=float))
    R = np.array([[float(input_weight)]])
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UserError(f"motion_controller: the LQR has no stabilising solution ({exc})") from None
    K = np.linalg.solve(R, B.T @ P).reshape(-1)
    ki, kp, kd = (-K).tolist()
    b_vector = np.array([0.0, 0.0, gain])
    return PidGains(kp=kp, ki=ki, kd=kd, riccati=P, sliding_weights=P @ b_vector)


def motion_gains(config: Config) -> PidGains:
    """The LQR-tuned motion PID of ``config``.

    Parameters
    ----------
    config
        The configuration (the stage model, ``[motion_controller]`` LQR weights).

    Returns
    -------
    PidGains
        The gains.
    """
    return lqr_pid_gains(
        config.stage.gain_mm_per_v_s2,
        config.stage.pole_rad_s,
        config.motion_controller.lqr_state_weights,
        config.motion_controller.lqr_input_weight,
    )
