"""Friction compensation and the adaptive sliding-mode term of eq. (1).

Asymmetric Coulomb compensation
    ``sigma sign(x') - delta |sign(x')|``: ``sigma - delta`` when moving toward the patient,
    ``-(sigma + delta)`` when moving away. ``sign`` is smoothed to a linear ramp over
    ``|x'| < sign_band`` so that encoder noise at rest does not toggle the full compensation.

Adaptive sliding mode
    ``k_s sat(s / phi)`` with the sliding variable ``s = E^T P B`` and a boundary layer ``phi``
    against chattering. The gain adapts as ``k_s' = Proj(rho_1 |s|, k_s)``; adaptation stops
    inside the boundary layer (a dead zone, so that noise does not ratchet k_s up), and the
    smooth projection keeps ``k_s`` in ``[0, k_max + width]`` with a continuous update law.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.layout import packed


class FrictionParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    coulomb_enabled: int = 1
    sigma: int = 1  # V
    delta: int = 1  # V
    inverse_sign_band: int = 1  # 1 / velocity band of the smoothed sign, s/mm
    sliding_enabled: int = 1
    rho: int = 1  # adaptation gain rho_1
    boundary: int = 1  # boundary layer phi
    k_max: int = 1  # V
    projection_width: int = 1  # V
    weight_integral: int = 1  # sliding weights P B for [int e, e, e']
    weight_error: int = 1
    weight_rate: int = 1
    ts: int = 1  # s
    inverse_boundary: int = 1  # 1 / boundary layer


class FrictionState(NamedTuple):
    """State layout: field sizes."""

    k_hat: int = 1  # the adapted switching gain, V


PARAMS, N_PARAMS = packed(FrictionParams)
STATE, N_STATE = packed(FrictionState)


@njit(cache=True, inline="always", error_model="numpy")
def saturate(value: float) -> float:
    """``value`` clipped to [-1, 1]: the boundary-layer version of sign.

    Parameters
    ----------
    value
        Any number.

    Returns
    -------
    float
        ``min(max(value, -1), 1)``.
    """
    return min(max(value, -1.0), 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def coulomb_compensation(p: NDArray[np.float64], velocity: float, p_at: int = 0) -> float:
    """The asymmetric Coulomb compensation for the estimated velocity, in V.

    Parameters
    ----------
    p
        A vector holding the block's parameters (:class:`FrictionParams`).
    velocity
        The estimated stage velocity, mm/s.
    p_at
        Where the block lies in ``p``.

    Returns
    -------
    float
        The compensation voltage (0 when disabled).
    """
    if p[p_at + PARAMS.coulomb_enabled] == 0.0:
        return 0.0
    direction = saturate(velocity * p[p_at + PARAMS.inverse_sign_band])
    return p[p_at + PARAMS.sigma] * direction - p[p_at + PARAMS.delta] * abs(direction)


@njit(cache=True, inline="always", error_model="numpy")
def smooth_projection(update: float, estimate: float, upper: float, width: float) -> float:
    """Smooth projection of ``update`` keeping ``estimate`` within ``[0, upper + width]``.

    Inside the bounds the update passes unchanged. Past a bound, an update that pushes further
    out is scaled down linearly to zero across the band of ``width``.

    Parameters
    ----------
    update
        The unprojected rate of the estimate.
    estimate
        The estimate now.
    upper, width
        The upper bound and the width of the band past either bound.

    Returns
    -------
    float
        The projected update.
    """
    if estimate > upper and update > 0.0:
        return update * max(0.0, 1.0 - (estimate - upper) / width)
    if estimate < 0.0 and update < 0.0:
        return update * max(0.0, 1.0 + estimate / width)
    return update


@njit(cache=True, inline="always", error_model="numpy")
def sliding_mode_step(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    integral: float,
    error: float,
    rate: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """The adaptive sliding-mode term for the error state ``E``, in V; adapts ``k_s``.

    Parameters
    ----------
    p, state
        Vectors holding the block's parameters (:class:`FrictionParams`) and state
        (:class:`FrictionState`); ``state`` is advanced in place.
    integral, error, rate
        The error state ``[int e, e, e']`` of the motion controller.
    p_at, s_at
        Where the block lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The switching term, V (0 when disabled).
    """
    if p[p_at + PARAMS.sliding_enabled] == 0.0:
        return 0.0
    s = (
        p[p_at + PARAMS.weight_integral] * integral
        + p[p_at + PARAMS.weight_error] * error
        + p[p_at + PARAMS.weight_rate] * rate
    )
    k_hat = state[s_at + STATE.k_hat]
    output = k_hat * saturate(s * p[p_at + PARAMS.inverse_boundary])
    excess = abs(s) - p[p_at + PARAMS.boundary]
    if excess > 0.0:
        k_hat += p[p_at + PARAMS.ts] * smooth_projection(
            p[p_at + PARAMS.rho] * excess,
            k_hat,
            p[p_at + PARAMS.k_max],
            p[p_at + PARAMS.projection_width],
        )
        # a large discrete step could jump past the band the continuous law never leaves
        state[s_at + STATE.k_hat] = min(
            k_hat, p[p_at + PARAMS.k_max] + p[p_at + PARAMS.projection_width]
        )
    return output
