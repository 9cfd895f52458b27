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

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import MAX_PLANT_SUBSTEPS as MAX_SUBSTEPS
from headmotion.config import Config
from headmotion.lti import MAX_ORDER, StateSpace

# parameter layout
ONE_SIDED = 0
ORDER = 1
SUBSTEPS = 2
OUTPUT_D = 3
OUTPUT_C = 4  # MAX_ORDER
PERIOD_A = OUTPUT_C + MAX_ORDER  # Phi^N, MAX_ORDER x MAX_ORDER row-major
LOAD_GAINS = PERIOD_A + MAX_ORDER * MAX_ORDER  # column j = Phi^(N-1-j) Gamma, row-major by state
N_PARAMS = LOAD_GAINS + MAX_ORDER * MAX_SUBSTEPS

# state layout
N_STATE = 2 * MAX_ORDER  # the states, then scratch for the update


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
        """The true membrane of ``config`` (stiffness ratio and damping scale applied)."""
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
        """P_f at the plant sub-step, zero-order hold on the load."""
        return self.continuous.discretize(self.substep_s, "zoh")

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`contact_force` and :func:`contact_period`."""
        system = self.discrete()
        n, substeps = system.order, self.substeps
        if n > MAX_ORDER:
            raise ValueError(f"membrane order {n} exceeds {MAX_ORDER}")
        if substeps > MAX_SUBSTEPS:
            raise ValueError(f"{substeps} sub-steps exceed {MAX_SUBSTEPS}")
        p = np.zeros(N_PARAMS)
        p[ONE_SIDED] = 1.0 if self.one_sided else 0.0
        p[ORDER] = n
        p[SUBSTEPS] = substeps
        p[OUTPUT_D] = system.D
        p[OUTPUT_C : OUTPUT_C + n] = system.C
        period = np.zeros((MAX_ORDER, MAX_ORDER))
        period[:n, :n] = np.linalg.matrix_power(system.A, substeps)
        p[PERIOD_A:LOAD_GAINS] = period.reshape(-1)
        gains = np.zeros((MAX_ORDER, MAX_SUBSTEPS))
        for j in range(substeps):
            gains[:n, j] = np.linalg.matrix_power(system.A, substeps - 1 - j) @ system.B
        p[LOAD_GAINS:] = gains.reshape(-1)
        return p

    def initial_state(self, indentation: float) -> NDArray[np.float64]:
        """The membrane at rest under a constant ``indentation`` (mm)."""
        state = np.zeros(N_STATE)
        system = self.discrete()
        state[: system.order] = system.steady_state(indentation)
        return state


@njit(cache=True, inline="always", error_model="numpy")
def membrane_load(p: NDArray[np.float64], indentation: float) -> float:
    """The indentation that loads the membrane: only pushing counts with one-sided contact."""
    return max(indentation, 0.0) if p[ONE_SIDED] != 0.0 else indentation


@njit(cache=True, inline="always", error_model="numpy")
def contact_force(p: NDArray[np.float64], state: NDArray[np.float64], indentation: float) -> float:
    """The contact force for the current membrane state and indentation, in N."""
    force = p[OUTPUT_D] * membrane_load(p, indentation)
    for i in range(int(p[ORDER])):
        force += p[OUTPUT_C + i] * state[i]
    if p[ONE_SIDED] != 0.0 and (force < 0.0 or indentation <= 0.0):
        return 0.0
    return force


@njit(cache=True, inline="always", error_model="numpy")
def contact_period(
    p: NDArray[np.float64], state: NDArray[np.float64], loads: NDArray[np.float64]
) -> None:
    """Advance the membrane one control period, given each sub-step's load (in place)."""
    n = int(p[ORDER])
    substeps = int(p[SUBSTEPS])
    for i in range(n):
        acc = 0.0
        row = PERIOD_A + i * MAX_ORDER
        for k in range(n):
            acc += p[row + k] * state[k]
        gains = LOAD_GAINS + i * MAX_SUBSTEPS
        for j in range(substeps):
            acc += p[gains + j] * loads[j]
        state[MAX_ORDER + i] = acc
    for i in range(n):
        state[i] = state[MAX_ORDER + i]
