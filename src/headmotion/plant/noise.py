"""Reproducible Gaussian noise for the simulated sensors.

Noise is counter-based: the draw for sample ``k`` of a scenario with seed ``s`` is a pure function
of ``(s, k)``. A scenario therefore produces the same noise whether it runs alone, inside a batch,
in any chunk or on any number of threads, which a shared sequential generator cannot promise
under ``numba.prange``. The mixing function is SplitMix64 (Steele, Lea and Flood, 2014), and the
normal pair comes from the Box-Muller transform.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_POW_53 = 9007199254740992.0


@njit(cache=True, inline="always", error_model="numpy")
def splitmix64(value: np.uint64) -> np.uint64:
    """The SplitMix64 finaliser of ``value``: a 64-bit mix with full avalanche.

    Parameters
    ----------
    value
        A 64-bit word.

    Returns
    -------
    numpy.uint64
        The mixed word.
    """
    z = value + _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always", error_model="numpy")
def uniform_open(key: np.uint64, counter: np.uint64) -> float:
    """A uniform draw in (0, 1) for ``(key, counter)``.

    Parameters
    ----------
    key
        The stream key.
    counter
        The draw's index in the stream.

    Returns
    -------
    float
        The draw, never 0 or 1.
    """
    bits = splitmix64(key ^ splitmix64(counter))
    return ((bits >> _S11) + 0.5) / _TWO_POW_53


@njit(cache=True, inline="always", error_model="numpy")
def stream_key(seed: int) -> np.uint64:
    """The key of the noise stream of ``seed``; the kernel computes it once per scenario.

    Parameters
    ----------
    seed
        The noise seed.

    Returns
    -------
    numpy.uint64
        The key.
    """
    return splitmix64(np.uint64(seed))


@njit(cache=True, inline="always", error_model="numpy")
def _radius_angle(key: np.uint64, sample: int) -> tuple[float, float]:
    counter = np.uint64(sample) << np.uint64(1)
    u1 = uniform_open(key, counter)
    u2 = uniform_open(key, counter + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)), 2.0 * math.pi * u2


@njit(cache=True, inline="always", error_model="numpy")
def keyed_normal_pair(key: np.uint64, sample: int) -> tuple[float, float]:
    """:func:`normal_pair` for a stream key from :func:`stream_key` (inside compiled code).

    Parameters
    ----------
    key
        The stream key.
    sample
        The sample index.

    Returns
    -------
    first, second
        Two independent standard normal draws.
    """
    radius, angle = _radius_angle(key, sample)
    return radius * math.cos(angle), radius * math.sin(angle)


@njit(cache=True, inline="always", error_model="numpy")
def keyed_standard_normal(key: np.uint64, sample: int) -> float:
    """The first draw of :func:`keyed_normal_pair`, without computing the second.

    Parameters
    ----------
    key
        The stream key.
    sample
        The sample index.

    Returns
    -------
    float
        A standard normal draw.
    """
    radius, angle = _radius_angle(key, sample)
    return radius * math.cos(angle)


@njit(cache=True, inline="always", error_model="numpy")
def normal_pair(seed: int, sample: int) -> tuple[float, float]:
    """Two independent standard normal draws for sample ``sample`` of stream ``seed``.

    Parameters
    ----------
    seed
        The noise seed.
    sample
        The sample index.

    Returns
    -------
    first, second
        Two independent standard normal draws.
    """
    return keyed_normal_pair(stream_key(seed), sample)
