"""Model structures of the identification: which coefficients are free, and how they form
the transfer function's numerator and denominator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from headmotion.errors import UserError
from headmotion.lti import MAX_ORDER

Array = NDArray[np.float64]
Complex = NDArray[np.complex128]
ModelName = Literal["membrane", "stage"]

MODELS: tuple[str, ...] = ("membrane", "stage")

MAX_STATES = MAX_ORDER - 1
"""Most states an identified model may have.

The DOB realises ``Q P_fn^-1``, one state more than P_fn, in the packed layout of
:mod:`headmotion.lti` (``MAX_ORDER`` states), and the config accepts P_fn up to this order.
"""

MEMBRANE_COLUMNS: tuple[str, ...] = ("t_s", "x_mm", "d_mm", "force_measured_n")
STAGE_COLUMNS: tuple[str, ...] = ("t_s", "u_v", "x_mm")
CONTACT_COLUMN = "contact"


# --------------------------------------------------------------------------------------------
# model structures


@dataclass(frozen=True)
class Structure:
    """A model structure: the free coefficients and how they form num(s) and den(s).

    Parameters
    ----------
    model
        ``"membrane"`` or ``"stage"``.
    numerator_order, denominator_order
        Orders of the fitted numerator and denominator. For the stage the denominator is
        ``s D(s)`` and ``denominator_order`` counts the poles besides the integrator.
    drift
        Degree of a polynomial output drift estimated with the initial state (0: none; 2 for
        ``--detrend``: a slowly drifting sensor, or a stage creeping under asymmetric friction).
    """

    model: ModelName
    numerator_order: int
    denominator_order: int
    drift: int = 0

    @property
    def integrator(self) -> bool:
        """Whether the model has a fixed pole at s = 0 (the stage)."""
        return self.model == "stage"

    @property
    def hold(self) -> Literal["foh", "zoh"]:
        """How the input moves between samples: linearly (membrane) or held (stage)."""
        return "zoh" if self.integrator else "foh"

    @property
    def states(self) -> int:
        """Number of states of the model."""
        return self.denominator_order + (1 if self.integrator else 0)

    @property
    def n_free(self) -> int:
        """Number of fitted coefficients."""
        return self.numerator_order + 1 + self.denominator_order

    @property
    def offset(self) -> bool:
        """Whether a constant output offset is estimated (not for an integrating model)."""
        return not self.integrator

    @property
    def n_nuisance(self) -> int:
        """Initial-state, offset and drift terms eliminated by linear least squares."""
        return self.states + (1 if self.offset else 0) + self.drift

    @property
    def label(self) -> str:
        """``1/2`` for a membrane, ``1`` for a stage (poles besides the integrator)."""
        if self.integrator:
            return str(self.denominator_order)
        return f"{self.numerator_order}/{self.denominator_order}"

    def parameter_names(self) -> list[str]:
        """Names of the free coefficients, in the order of the parameter vector."""
        m, n = self.numerator_order, self.denominator_order
        if self.integrator and m == 0 and n == 1:
            return ["gain_mm_per_v_s2", "pole_rad_s"]
        names = [f"b{i}" for i in range(m, -1, -1)]
        return names + [f"a{i}" for i in range(n - 1, -1, -1)]

    def coefficients(self, theta: Array) -> tuple[Array, Array]:
        """num(s) and den(s), highest power first, from the parameter vector."""
        m = self.numerator_order
        num = np.asarray(theta[: m + 1], dtype=float)
        den = np.concatenate([[1.0], theta[m + 1 :]])
        if self.integrator:
            den = np.concatenate([den, [0.0]])
        return num, den

    def theta(self, num: Array, den: Array) -> Array:
        """The parameter vector of a monic ``den`` (without the integrator for the stage)."""
        den = np.asarray(den, dtype=float)
        return np.concatenate([np.asarray(num, dtype=float) / den[0], den[1:] / den[0]])

    def check(self, text: str | None = None) -> None:
        """Refuse orders outside the supported range (``text``: the ``--order`` as typed)."""
        m, n = self.numerator_order, self.denominator_order
        source = f"--order {self.label if text is None else text}"
        if self.integrator:
            if n < 1:
                raise UserError(f"{source}: the stage needs at least 1 pole besides the integrator")
            if self.states > MAX_STATES:
                raise UserError(
                    f"{source}: {n} poles plus the integrator make {self.states} states, "
                    f"above the limit of {MAX_STATES} (allowed: 1 to {MAX_STATES - 1})"
                )
            return
        if n < 1 or m < 0 or m >= n:
            raise UserError(
                f"{source}: the membrane model must be strictly proper with "
                "0 <= numerator order < denominator order"
            )
        if n > MAX_STATES:
            raise UserError(
                f"{source}: denominator order {n} exceeds the limit of {MAX_STATES} "
                f"states (the DOB realises Q P_fn^-1 with one state more, and packed models "
                f"hold at most headmotion.lti.MAX_ORDER = {MAX_ORDER})"
            )


def parse_order(model: str, text: str | None) -> Structure:
    """Parse ``--order`` for a model.

    For the membrane ``N`` means numerator N-1 over denominator N, and ``M/N`` gives both
    (M must be N-1: the config's P_fn has relative degree 1 because the DOB inverts it). For
    the stage ``P`` is the number of poles besides the integrator.

    Raises
    ------
    UserError
        For a malformed or unsupported order.
    """
    if model not in MODELS:
        raise UserError(f"--model {model!r}: unknown model (allowed: {', '.join(MODELS)})")
    name: ModelName = "membrane" if model == "membrane" else "stage"
    if text is None:
        structure = Structure(name, 1, 2) if name == "membrane" else Structure(name, 0, 1)
        structure.check()
        return structure
    parts = text.split("/")
    try:
        numbers = [int(part.strip()) for part in parts]
    except ValueError:
        expected = "N or M/N" if name == "membrane" else "P (poles besides the integrator)"
        raise UserError(f"--order {text!r}: not an order (expected {expected})") from None
    if name == "stage":
        if len(numbers) != 1:
            raise UserError(
                f"--order {text!r}: the stage order is one number P, the poles besides the "
                "integrator (P_m = b/(s D(s)) with D of order P)"
            )
        structure = Structure(name, 0, numbers[0])
        structure.check(text)
        return structure
    if len(numbers) == 1:
        numbers = [numbers[0] - 1, numbers[0]]
    if len(numbers) != 2:
        raise UserError(f"--order {text!r}: expected N or M/N")
    structure = Structure(name, numbers[0], numbers[1])
    structure.check(text)
    if numbers[0] != numbers[1] - 1:
        raise UserError(
            f"--order {text}: the config's P_fn must have relative degree 1 (numerator order "
            f"= denominator order - 1, since the DOB inverts it); use --order "
            f"{numbers[1] - 1}/{numbers[1]}"
        )
    return structure
