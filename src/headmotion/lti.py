"""Linear time-invariant blocks shared by the simulator, the runtime and the analysis.

A continuous transfer function is realised and discretised here once (with scipy), then packed
into a flat ``float64`` parameter vector that the compiled per-sample code reads. The packed
layout has room for systems up to :data:`MAX_ORDER` states, so a block's parameter vector has a
fixed length whatever the model order, and batches of scenarios stack into 2-D arrays.

Packed layout (``SS_PARAMS`` entries)::

    [order, A (MAX_ORDER x MAX_ORDER, row-major), B (MAX_ORDER), C (MAX_ORDER), D]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal
from numba import njit
from numpy.typing import NDArray

MAX_ORDER = 6
SS_ORDER = 0
SS_A = 1
SS_B = SS_A + MAX_ORDER * MAX_ORDER
SS_C = SS_B + MAX_ORDER
SS_D = SS_C + MAX_ORDER
SS_PARAMS = SS_D + 1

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

    def packed(self) -> NDArray[np.float64]:
        """The flat parameter vector read by :func:`ss_step`."""
        n = self.order
        if n > MAX_ORDER:
            raise ValueError(f"order {n} exceeds MAX_ORDER = {MAX_ORDER}")
        p = np.zeros(SS_PARAMS)
        p[SS_ORDER] = n
        a = np.zeros((MAX_ORDER, MAX_ORDER))
        a[:n, :n] = self.A
        p[SS_A:SS_B] = a.reshape(-1)
        p[SS_B : SS_B + n] = self.B
        p[SS_C : SS_C + n] = self.C
        p[SS_D] = self.D
        return p


@njit(cache=True)
def ss_output(p: NDArray[np.float64], state: NDArray[np.float64], u: float) -> float:
    """Output ``y = C x + D u`` of a packed system, without advancing it."""
    n = int(p[SS_ORDER])
    y = p[SS_D] * u
    for i in range(n):
        y += p[SS_C + i] * state[i]
    return y


@njit(cache=True)
def ss_advance(p: NDArray[np.float64], state: NDArray[np.float64], u: float) -> None:
    """Advance a packed discrete system one sample: ``x <- A x + B u`` (in place)."""
    n = int(p[SS_ORDER])
    # The new state is built in the scratch half of the vector so nothing is allocated.
    for i in range(n):
        acc = p[SS_B + i] * u
        row = SS_A + i * MAX_ORDER
        for j in range(n):
            acc += p[row + j] * state[j]
        state[MAX_ORDER + i] = acc
    for i in range(n):
        state[i] = state[MAX_ORDER + i]


@njit(cache=True)
def ss_step(p: NDArray[np.float64], state: NDArray[np.float64], u: float) -> float:
    """One sample of a packed discrete system: returns ``y[k]`` and advances the state."""
    y = ss_output(p, state, u)
    ss_advance(p, state, u)
    return y


SS_STATE = 2 * MAX_ORDER
"""Length of a packed state vector: the states plus scratch space for the update."""


def packed_state(system: StateSpace, u: float = 0.0) -> NDArray[np.float64]:
    """A packed state vector (with scratch space) at the equilibrium for input ``u``."""
    state = np.zeros(SS_STATE)
    state[: system.order] = system.steady_state(u)
    return state
