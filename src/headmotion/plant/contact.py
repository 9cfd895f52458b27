"""The membrane contact: F = P_f (x - d), and the tube can push but not pull.

The true membrane ``P_f`` is a linear viscoelastic model driven by the indentation
``x - d`` (stage position minus membrane position). With one-sided contact:

* only a positive indentation loads the membrane; at a gap its internal state relaxes toward
  zero force, as a free membrane does;
* the contact force is never negative: when the linear model would pull, the tube has left the
  membrane, ``F = 0`` and the sample counts as contact lost.

Without one-sided contact (the ``ideal`` preset) ``F = P_f (x - d)`` exactly, of either sign.

The model is integrated at the plant sub-step h with a zero-order hold on each sub-step's load
(the mean indentation over it). Since the membrane is linear in its load, the N sub-steps of a
control period are fused into one update, ``z <- Phi^N z + sum_j Phi^(N-1-j) Gamma load_j``,
with the matrices precomputed: the same result as stepping N times, at a fraction of the cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import MAX_PLANT_SUBSTEPS as MAX_SUBSTEPS
from headmotion.config import Config
from headmotion.layout import packed, span
from headmotion.lti import MAX_ORDER, StateSpace


class ContactParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    one_sided: int = 1  # 1: the tube can push but not pull
    order: int = 1  # states of the membrane model
    substeps: int = 1  # plant sub-steps per control period
    output_d: int = 1  # D of the sub-step model, N/mm
    output_c: int = MAX_ORDER  # C
    period_a: int = MAX_ORDER * MAX_ORDER  # Phi^N, row-major
    load_gains: int = MAX_ORDER * MAX_SUBSTEPS  # column j = Phi^(N-1-j) Gamma, row-major by state


class ContactState(NamedTuple):
    """State layout: field sizes."""

    membrane: int = MAX_ORDER  # the membrane model's states
    scratch: int = MAX_ORDER  # the update's new states, before they are copied back
    loads: int = MAX_SUBSTEPS  # in: the period's sub-step loads (indentations), mm


PARAMS, N_PARAMS = packed(ContactParams)
STATE, N_STATE = packed(ContactState)


@dataclass(frozen=True)
class MembraneModel:
    """The true membrane P_f(s) = num(s)/den(s) in N/mm.

    Parameters
    ----------
    numerator, denominator
        Coefficients, highest power first.
    substep_s
        Plant integration step, s.
    substeps
        Sub-steps per control period.
    one_sided
        Whether contact can be lost (F >= 0).
    """

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    substep_s: float
    substeps: int = 1
    one_sided: bool = True

    @classmethod
    def from_config(cls, config: Config) -> MembraneModel:
        """The true membrane of ``config`` (stiffness ratio and damping scale applied).

        Parameters
        ----------
        config
            The configuration (``[membrane]`` and the plant sub-step).

        Returns
        -------
        MembraneModel
            The membrane.
        """
        num, den = config.membrane.true_coefficients()
        return cls(
            tuple(num),
            tuple(den),
            config.simulation.control_period_s / config.simulation.plant_substeps,
            config.simulation.plant_substeps,
            config.membrane.one_sided,
        )

    @property
    def continuous(self) -> StateSpace:
        """The continuous realisation of P_f."""
        return StateSpace.from_tf(list(self.numerator), list(self.denominator))

    @property
    def dc_stiffness(self) -> float:
        """DC gain of P_f in N/mm."""
        return self.numerator[-1] / self.denominator[-1]

    def discrete(self) -> StateSpace:
        """P_f at the plant sub-step, zero-order hold on the load.

        Returns
        -------
        StateSpace
            The discrete model.
        """
        return self.continuous.discretize(self.substep_s, "zoh")

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`contact_force` and :func:`contact_period`.

        Returns
        -------
        numpy.ndarray
            :class:`ContactParams`.

        Raises
        ------
        ValueError
            When the model has more than ``MAX_ORDER`` states or the period more than
            ``MAX_PLANT_SUBSTEPS`` sub-steps.
        """
        system = self.discrete()
        n, substeps = system.order, self.substeps
        if n > MAX_ORDER:
            raise ValueError(f"membrane order {n} exceeds {MAX_ORDER}")
        if substeps > MAX_SUBSTEPS:
            raise ValueError(f"{substeps} sub-steps exceed {MAX_SUBSTEPS}")
        p = np.zeros(N_PARAMS)
        p[PARAMS.one_sided] = 1.0 if self.one_sided else 0.0
        p[PARAMS.order] = n
        p[PARAMS.substeps] = substeps
        p[PARAMS.output_d] = system.D
        p[PARAMS.output_c : PARAMS.output_c + n] = system.C
        period = np.zeros((MAX_ORDER, MAX_ORDER))
        period[:n, :n] = np.linalg.matrix_power(system.A, substeps)
        p[span(ContactParams, "period_a")] = period.reshape(-1)
        gains = np.zeros((MAX_ORDER, MAX_SUBSTEPS))
        for j in range(substeps):
            gains[:n, j] = np.linalg.matrix_power(system.A, substeps - 1 - j) @ system.B
        p[span(ContactParams, "load_gains")] = gains.reshape(-1)
        return p

    def initial_state(self, indentation: float) -> NDArray[np.float64]:
        """The membrane at rest under a constant indentation.

        Parameters
        ----------
        indentation
            ``x - d``, mm.

        Returns
        -------
        numpy.ndarray
            :class:`ContactState`.
        """
        state = np.zeros(N_STATE)
        system = self.discrete()
        state[STATE.membrane : STATE.membrane + system.order] = system.steady_state(indentation)
        return state


@njit(cache=True, inline="always", error_model="numpy")
def membrane_load(p: NDArray[np.float64], indentation: float, p_at: int = 0) -> float:
    """The indentation that loads the membrane: only pushing counts with one-sided contact.

    Parameters
    ----------
    p
        A vector holding the membrane's parameters (:class:`ContactParams`).
    indentation
        ``x - d``, mm.
    p_at
        Where the membrane lies in ``p``.

    Returns
    -------
    float
        The load, mm.
    """
    return max(indentation, 0.0) if p[p_at + PARAMS.one_sided] != 0.0 else indentation


@njit(cache=True, inline="always", error_model="numpy")
def contact_force(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    indentation: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """The contact force for the current membrane state and indentation.

    Parameters
    ----------
    p, state
        Vectors holding the membrane's parameters (:class:`ContactParams`) and state
        (:class:`ContactState`).
    indentation
        ``x - d``, mm.
    p_at, s_at
        Where the membrane lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The force, N (0 once the tube has left a one-sided membrane).
    """
    force = p[p_at + PARAMS.output_d] * membrane_load(p, indentation, p_at)
    for i in range(int(p[p_at + PARAMS.order])):
        force += p[p_at + PARAMS.output_c + i] * state[s_at + STATE.membrane + i]
    if p[p_at + PARAMS.one_sided] != 0.0 and (force < 0.0 or indentation <= 0.0):
        return 0.0
    return force


@njit(cache=True, inline="always", error_model="numpy")
def contact_period(
    p: NDArray[np.float64], state: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> None:
    """Advance the membrane one control period from the sub-step loads in its state.

    Parameters
    ----------
    p, state
        Vectors holding the membrane's parameters (:class:`ContactParams`) and state
        (:class:`ContactState`, whose ``loads`` the caller has written); ``state`` is advanced
        in place.
    p_at, s_at
        Where the membrane lies inside larger parameter and state vectors.
    """
    n = int(p[p_at + PARAMS.order])
    substeps = int(p[p_at + PARAMS.substeps])
    states = s_at + STATE.membrane
    scratch = s_at + STATE.scratch
    loads = s_at + STATE.loads
    for i in range(n):
        acc = 0.0
        row = p_at + PARAMS.period_a + i * MAX_ORDER
        for k in range(n):
            acc += p[row + k] * state[states + k]
        gains = p_at + PARAMS.load_gains + i * MAX_SUBSTEPS
        for j in range(substeps):
            acc += p[gains + j] * state[loads + j]
        state[scratch + i] = acc
    for i in range(n):
        state[states + i] = state[scratch + i]
