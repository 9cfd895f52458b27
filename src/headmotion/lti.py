"""Linear time-invariant blocks shared by the simulator, the runtime and the analysis.

A continuous transfer function is realised and discretised here once (with scipy). A discrete
SISO filter is then packed into a flat ``float64`` parameter vector that the compiled
per-sample code reads (:class:`DigitalFilter`, :func:`filter_step`). The packed layout has
room for :data:`MAX_ORDER` states, so a block's parameter vector has a fixed length whatever
the model order, and batches of scenarios stack into 2-D arrays.

Packed filter layout (:class:`FilterParams`, ``N_FILTER_PARAMS`` entries)::

    [order, b_0 .. b_MAX_ORDER, a_1 .. a_MAX_ORDER]     (a_0 = 1)

and its state is ``MAX_ORDER`` entries, the direct form's delays.

A filter of higher order with its poles near z = 1 is ill-conditioned as one polynomial: its DC
gain is a ratio of coefficient sums that cancel (for the Kalman estimator's fifth-order E_x at
1 kHz, ``a(1)`` is about 1.6e-11 of coefficients of order 10, so one rounding of one coefficient
moves its response at 0.1 Hz by about 4e-5, a third of ``1 - E_x`` there). Such a filter is
packed as a gain and a cascade of second-order sections instead (:class:`SectionFilter`,
layout :class:`SectionParams`), in the same ``N_FILTER_PARAMS`` entries, marked by a negative
count::

    [-n_sections, gain, (beta_1, beta_2, alpha_1, alpha_2) x SECTIONS]

each section ``(1 + beta_1 z^-1 + beta_2 z^-2)/(1 + alpha_1 z^-1 + alpha_2 z^-2)`` run in
direct form II transposed on its own two states; there the same rounding moves the response by
about 1e-11.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import scipy.signal
from numba import njit
from numpy.typing import NDArray

from headmotion.compiled import bounded
from headmotion.layout import packed

MAX_ORDER = 6


class FilterParams(NamedTuple):
    """Parameter layout of a packed :class:`DigitalFilter`: field sizes."""

    order: int = 1
    b: int = MAX_ORDER + 1  # b_0 .. b_MAX_ORDER
    a: int = MAX_ORDER  # a_1 .. a_MAX_ORDER (a_0 = 1)


FILTER, N_FILTER_PARAMS = packed(FilterParams)
N_FILTER_STATE = MAX_ORDER
"""State of a packed filter: the delays of its direct form (or two per section)."""
SECTIONS = MAX_ORDER // 2
"""Second-order sections a packed :class:`SectionFilter` holds at most."""


class SectionCoefficients(NamedTuple):
    """Layout of one second-order section of a :class:`SectionFilter`: field sizes."""

    beta_1: int = 1
    beta_2: int = 1
    alpha_1: int = 1
    alpha_2: int = 1


COEFFICIENT, N_SECTION_COEFFICIENTS = packed(SectionCoefficients)


class SectionParams(NamedTuple):
    """Parameter layout of a packed :class:`SectionFilter`: field sizes. It shares the first
    entry with :class:`FilterParams`, where a negative count marks the sections."""

    order: int = 1  # -n_sections
    gain: int = 1
    sections: int = SECTIONS * N_SECTION_COEFFICIENTS


SECTION, N_SECTION_PARAMS = packed(SectionParams)
assert N_SECTION_PARAMS == N_FILTER_PARAMS  # the two packings share one length
assert SECTION.order == FILTER.order

Method = Literal["tustin", "zoh"]
_SCIPY_METHOD = {"tustin": "bilinear", "zoh": "zoh"}


@dataclass(frozen=True)
class StateSpace:
    """A SISO state-space model ``x' = A x + B u, y = C x + D u`` (``dt`` set when discrete)."""

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: float
    dt: float | None = None

    @property
    def order(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @classmethod
    def from_tf(
        cls, num: list[float] | NDArray[np.float64], den: list[float] | NDArray[np.float64]
    ) -> StateSpace:
        """Realise a proper continuous transfer function (coefficients, highest power first)."""
        num_arr = np.atleast_1d(np.asarray(num, dtype=float))
        den_arr = np.atleast_1d(np.asarray(den, dtype=float))
        if num_arr.size > den_arr.size:
            raise ValueError("transfer function is not proper")
        A, B, C, D = scipy.signal.tf2ss(num_arr, den_arr)
        return cls(
            np.atleast_2d(A).astype(float),
            np.asarray(B, dtype=float).reshape(-1),
            np.asarray(C, dtype=float).reshape(-1),
            float(np.asarray(D).reshape(-1)[0]),
        )

    def discretize(self, dt: float, method: Method = "tustin") -> StateSpace:
        """The discrete equivalent at sample time ``dt`` (Tustin or zero-order hold)."""
        if self.dt is not None:
            raise ValueError("system is already discrete")
        if self.order == 0:
            return StateSpace(self.A, self.B, self.C, self.D, dt)
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete(
            (self.A, self.B.reshape(-1, 1), self.C.reshape(1, -1), np.array([[self.D]])),
            dt,
            method=_SCIPY_METHOD[method],
        )
        return StateSpace(
            np.asarray(Ad, dtype=float),
            np.asarray(Bd, dtype=float).reshape(-1),
            np.asarray(Cd, dtype=float).reshape(-1),
            float(np.asarray(Dd).reshape(-1)[0]),
            dt,
        )

    def steady_state(self, u: float) -> NDArray[np.float64]:
        """The equilibrium state for a constant input ``u``."""
        n = self.order
        if n == 0:
            return np.zeros(0)
        if self.dt is None:
            return np.asarray(-np.linalg.solve(self.A, self.B * u), dtype=float)
        return np.asarray(np.linalg.solve(np.eye(n) - self.A, self.B * u), dtype=float)

    def dc_gain(self) -> float:
        """Steady-state output per unit constant input."""
        x = self.steady_state(1.0)
        return float(self.C @ x + self.D)


@dataclass(frozen=True)
class DigitalFilter:
    """A discrete SISO filter ``b(z)/a(z)`` run in direct form II transposed, as
    ``scipy.signal.lfilter`` runs it, with the state held outside (``lfilter``'s ``zi``).

    Parameters
    ----------
    b, a
        Coefficients in powers of z^-1, ``a[0] = 1``, equal lengths (order + 1).
    """

    b: NDArray[np.float64]
    a: NDArray[np.float64]

    @classmethod
    def from_state_space(cls, system: StateSpace) -> DigitalFilter:
        """The transfer function of a discrete state-space model."""
        if system.dt is None:
            raise ValueError("a digital filter needs a discrete system")
        num, den = scipy.signal.ss2tf(
            system.A, system.B.reshape(-1, 1), system.C.reshape(1, -1), np.array([[system.D]])
        )
        b = np.atleast_1d(np.asarray(num, dtype=float).reshape(-1))
        a = np.atleast_1d(np.asarray(den, dtype=float).reshape(-1))
        b = np.concatenate([np.zeros(len(a) - len(b)), b])
        return cls(b / a[0], a / a[0])

    @property
    def order(self) -> int:
        """Number of states."""
        return len(self.a) - 1

    def packed(self) -> NDArray[np.float64]:
        """The flat parameter vector read by :func:`filter_step`."""
        n = self.order
        if n > MAX_ORDER:
            raise ValueError(f"order {n} exceeds MAX_ORDER = {MAX_ORDER}")
        p = np.zeros(N_FILTER_PARAMS)
        p[FILTER.order] = n
        p[FILTER.b : FILTER.b + n + 1] = self.b
        p[FILTER.a : FILTER.a + n] = self.a[1:]
        return p

    def steady_state(self, u: float) -> NDArray[np.float64]:
        """The state (length :data:`MAX_ORDER`) of the filter settled at a constant input."""
        state = np.zeros(MAX_ORDER)
        if self.order:
            state[: self.order] = scipy.signal.lfilter_zi(self.b, self.a) * u
        return state


@dataclass(frozen=True)
class SectionFilter:
    """A discrete SISO filter as a gain and a cascade of second-order sections, each run in
    direct form II transposed (``scipy.signal.sosfilt``'s form), the state held outside.

    Parameters
    ----------
    gain
        The numerator's leading coefficient, applied at the input.
    sections
        One row ``(beta_1, beta_2, alpha_1, alpha_2)`` per section, at most :data:`SECTIONS`:
        ``(1 + beta_1 z^-1 + beta_2 z^-2)/(1 + alpha_1 z^-1 + alpha_2 z^-2)``.
    """

    gain: float
    sections: NDArray[np.float64]

    @classmethod
    def tustin(
        cls, num: list[float] | tuple[float, ...], den: list[float] | tuple[float, ...], dt: float
    ) -> SectionFilter:
        """The Tustin equivalent of a proper continuous transfer function (coefficients,
        highest power first), from its poles and zeros, each near pole paired with its
        nearest zero.

        The roots are found in s, where they are well separated, and mapped one by one: the
        polynomial in z is never formed.
        """
        zeros, poles, k = scipy.signal.tf2zpk(np.asarray(num, float), np.asarray(den, float))
        if len(zeros) > len(poles):
            raise ValueError("transfer function is not proper")
        zd, pd, kd = scipy.signal.bilinear_zpk(zeros, poles, k, fs=1.0 / dt)
        sos = scipy.signal.zpk2sos(zd, pd, kd, pairing="nearest")
        if len(sos) > SECTIONS:
            raise ValueError(f"order {len(poles)} exceeds MAX_ORDER = {MAX_ORDER}")
        leading = sos[:, 0]
        if np.any(leading == 0.0):
            raise ValueError("a section with a zero at z = 0 cannot be normalised")
        sections = np.column_stack([sos[:, 1] / leading, sos[:, 2] / leading, sos[:, 4], sos[:, 5]])
        return cls(float(np.prod(leading)), sections)

    @property
    def order(self) -> int:
        """Number of states (two per section)."""
        return 2 * len(self.sections)

    def packed(self) -> NDArray[np.float64]:
        """The flat parameter vector read by :func:`filter_step`."""
        p = np.zeros(N_SECTION_PARAMS)
        p[SECTION.order] = -len(self.sections)
        p[SECTION.gain] = self.gain
        p[SECTION.sections : SECTION.sections + self.sections.size] = self.sections.ravel()
        return p

    def steady_state(self, u: float) -> NDArray[np.float64]:
        """The state (length :data:`MAX_ORDER`) of the filter settled at a constant input."""
        state = np.zeros(MAX_ORDER)
        level = self.gain * u
        for j, (b1, b2, a1, a2) in enumerate(self.sections):
            b, a = np.array([1.0, b1, b2]), np.array([1.0, a1, a2])
            state[2 * j : 2 * j + 2] = scipy.signal.lfilter_zi(b, a) * level
            level *= b.sum() / a.sum()
        return state

    def dc_gain(self) -> float:
        """Steady-state output per unit constant input."""
        gain = self.gain
        for b1, b2, a1, a2 in self.sections:
            gain *= (1.0 + b1 + b2) / (1.0 + a1 + a2)
        return float(gain)


@njit(cache=True, inline="always", error_model="numpy")
def filter_step(
    p: NDArray[np.float64], state: NDArray[np.float64], u: float, p_at: int = 0, s_at: int = 0
) -> float:
    """One sample of a packed :class:`DigitalFilter`: returns ``y[k]``, advances ``state``.

    Parameters
    ----------
    p, state
        Vectors holding the filter's parameters (:class:`FilterParams`) and its state.
    u
        The input sample.
    p_at, s_at
        Where the filter lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The output sample.
    """
    n = int(p[p_at + FILTER.order])
    if n < 0:  # a SectionFilter
        y = p[p_at + SECTION.gain] * u
        for j in range(bounded(-int(p[p_at + SECTION.order]), SECTIONS)):
            c = p_at + SECTION.sections + N_SECTION_COEFFICIENTS * j
            s = s_at + 2 * j
            out = y + state[s]
            state[s] = (
                state[s + 1] + p[c + COEFFICIENT.beta_1] * y - p[c + COEFFICIENT.alpha_1] * out
            )
            state[s + 1] = p[c + COEFFICIENT.beta_2] * y - p[c + COEFFICIENT.alpha_2] * out
            y = out
        return y
    b = p_at + FILTER.b
    a = p_at + FILTER.a
    if n == 0:
        return p[b] * u
    y = p[b] * u + state[s_at + 0]
    for i in range(bounded(n - 1, MAX_ORDER)):
        state[s_at + i] = state[s_at + i + 1] + p[b + i + 1] * u - p[a + i] * y
    state[s_at + n - 1] = p[b + n] * u - p[a + n - 1] * y
    return y


@njit(cache=True, inline="always", error_model="numpy")
def filter_dc_gain(p: NDArray[np.float64], p_at: int = 0) -> float:
    """The DC gain ``b(1)/a(1)`` of a packed :class:`DigitalFilter` or :class:`SectionFilter`.

    Parameters
    ----------
    p
        A vector holding the filter's parameters.
    p_at
        Where they lie in it.

    Returns
    -------
    float
        The gain at z = 1.
    """
    n = int(p[p_at + FILTER.order])
    if n < 0:  # a SectionFilter: the product of the sections' gains
        gain = p[p_at + SECTION.gain]
        for j in range(bounded(-int(p[p_at + SECTION.order]), SECTIONS)):
            c = p_at + SECTION.sections + N_SECTION_COEFFICIENTS * j
            gain *= (1.0 + p[c + COEFFICIENT.beta_1] + p[c + COEFFICIENT.beta_2]) / (
                1.0 + p[c + COEFFICIENT.alpha_1] + p[c + COEFFICIENT.alpha_2]
            )
        return gain
    numerator = 0.0
    denominator = 1.0
    for i in range(bounded(n + 1, MAX_ORDER + 1)):
        numerator += p[p_at + FILTER.b + i]
    for i in range(bounded(n, MAX_ORDER)):
        denominator += p[p_at + FILTER.a + i]
    return numerator / denominator
