"""The membrane contact: F = P_f (x - d), and the tube can push but not pull.

The true membrane ``P_f`` is a linear viscoelastic model driven by the indentation
``x - d`` (stage position minus membrane position). With one-sided contact:

* only a positive indentation loads the membrane; at a gap its internal state relaxes toward
  zero force, as a free membrane does;
* the contact force is never negative: when the linear model would pull, the tube has left the
  membrane, ``F = 0`` and the sample counts as contact lost.

Without one-sided contact (the ``ideal`` preset) ``F = P_f (x - d)`` exactly, of either sign.
The model is integrated at the plant sub-step with a zero-order hold on the indentation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.lti import SS_PARAMS, SS_STATE, StateSpace, packed_state, ss_advance, ss_output

# parameter layout
ONE_SIDED = 0
MODEL = 1  # packed discrete state space of P_f at the sub-step
N_PARAMS = MODEL + SS_PARAMS

N_STATE = SS_STATE


@dataclass(frozen=True)
class MembraneModel:
    """The true membrane P_f(s) = num(s)/den(s) in N/mm.

    Parameters
    ----------
    numerator, denominator
        Coefficients, highest power first.
    substep_s
        Plant integration step, s.
    one_sided
        Whether contact can be lost (F >= 0).
    """

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    substep_s: float
    one_sided: bool = True

    @classmethod
    def from_config(cls, config: Config) -> MembraneModel:
        """The true membrane of ``config`` (stiffness ratio and damping scale applied)."""
        num, den = config.membrane.true_coefficients()
        return cls(
            tuple(num),
            tuple(den),
            config.simulation.control_period_s / config.simulation.plant_substeps,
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
        """P_f at the plant sub-step, zero-order hold on the indentation."""
        return self.continuous.discretize(self.substep_s, "zoh")

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`contact_substep`."""
        p = np.zeros(N_PARAMS)
        p[ONE_SIDED] = 1.0 if self.one_sided else 0.0
        p[MODEL:] = self.discrete().packed()
        return p

    def initial_state(self, indentation: float) -> NDArray[np.float64]:
        """The membrane at rest under a constant ``indentation`` (mm)."""
        return packed_state(self.discrete(), indentation)


@njit(cache=True)
def contact_force(p: NDArray[np.float64], state: NDArray[np.float64], indentation: float) -> float:
    """The contact force for the current membrane state and indentation, in N."""
    load = max(indentation, 0.0) if p[ONE_SIDED] != 0.0 else indentation
    force = ss_output(p[MODEL:], state, load)
    if p[ONE_SIDED] != 0.0 and (force < 0.0 or indentation <= 0.0):
        return 0.0
    return force


@njit(cache=True)
def contact_substep(p: NDArray[np.float64], state: NDArray[np.float64], indentation: float) -> None:
    """Advance the membrane one plant sub-step under ``indentation`` held (in place)."""
    load = max(indentation, 0.0) if p[ONE_SIDED] != 0.0 else indentation
    ss_advance(p[MODEL:], state, load)
