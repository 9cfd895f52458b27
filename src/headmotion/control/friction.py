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

import numpy as np
from numba import njit
from numpy.typing import NDArray

# parameter layout
FC_ENABLED = 0
SIGMA = 1
DELTA = 2
INV_SIGN_BAND = 3  # 1 / velocity band of the smoothed sign
SMC_ENABLED = 4
RHO = 5
BOUNDARY = 6
K_MAX = 7
PROJ_WIDTH = 8
W_INTEGRAL = 9  # sliding weights P B for [int e, e, e']
W_ERROR = 10
W_RATE = 11
TS = 12
INV_BOUNDARY = 13  # 1 / boundary layer
N_PARAMS = 14

# state layout
K_HAT = 0
N_STATE = 1


@njit(cache=True, inline="always", error_model="numpy")
def saturate(value: float) -> float:
    """``value`` clipped to [-1, 1]: the boundary-layer version of sign."""
    return min(max(value, -1.0), 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def coulomb_compensation(p: NDArray[np.float64], velocity: float, p_at: int = 0) -> float:
    """The asymmetric Coulomb compensation for the estimated velocity (mm/s), in V.

    ``p_at`` locates the block inside a larger parameter vector.
    """
    if p[p_at + FC_ENABLED] == 0.0:
        return 0.0
    direction = saturate(velocity * p[p_at + INV_SIGN_BAND])
    return p[p_at + SIGMA] * direction - p[p_at + DELTA] * abs(direction)


@njit(cache=True, inline="always", error_model="numpy")
def smooth_projection(update: float, estimate: float, upper: float, width: float) -> float:
    """Smooth projection of ``update`` keeping ``estimate`` within ``[0, upper + width]``.

    Inside the bounds the update passes unchanged. Past a bound, an update that pushes further
    out is scaled down linearly to zero across the band of ``width``.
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

    ``p_at`` and ``s_at`` locate the block inside larger parameter and state vectors.
    """
    if p[p_at + SMC_ENABLED] == 0.0:
        return 0.0
    s = p[p_at + W_INTEGRAL] * integral + p[p_at + W_ERROR] * error + p[p_at + W_RATE] * rate
    k_hat = state[s_at + K_HAT]
    output = k_hat * saturate(s * p[p_at + INV_BOUNDARY])
    excess = abs(s) - p[p_at + BOUNDARY]
    if excess > 0.0:
        k_hat += p[p_at + TS] * smooth_projection(
            p[p_at + RHO] * excess, k_hat, p[p_at + K_MAX], p[p_at + PROJ_WIDTH]
        )
        # a large discrete step could jump past the band the continuous law never leaves
        state[s_at + K_HAT] = min(k_hat, p[p_at + K_MAX] + p[p_at + PROJ_WIDTH])
    return output
