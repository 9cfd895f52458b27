"""The membrane contact: F = P_f (x - d) while the tube pushes, and a free surface after.

The true membrane ``P_f`` is a linear viscoelastic model, realised as ``z' = A z + B w``,
``F = C z`` (``D = 0``: the config requires relative degree one), driven by the indentation
``w = x - d`` (stage position minus membrane position) while the tube touches it.

With one-sided contact (the ``paper`` preset) the tube can push but not pull:

* **in contact** the membrane follows the indentation, of either sign: a viscoelastic membrane
  pulled back still pushes while its internal state carries force;
* **release** happens when the force would become negative. The state is projected onto
  ``C z = 0`` along ``B`` (the direction the indentation drives), and the free membrane then
  keeps ``F = C z = 0``: ``C z' = C A z + C B w = 0`` fixes the surface deflection
  ``w_free = -(C A z)/(C B)``, and the state moves by ``A_free = A - B (C A)/(C B)``, whose
  eigenvalues are the zeros of P_f (-1.478 rad/s for the paper's P_fn) and one at 0 (the
  direction that would carry force). The surface creeps back toward rest; the force neither
  jumps nor separates while the model still carries force;
* **re-contact** happens when the indentation reaches the free surface, ``x - d >= w_free``;
  the force then rises continuously from 0.

Without one-sided contact (the ``ideal`` preset) ``F = P_f (x - d)`` exactly, of either sign.

**A passive breakaway mount** (``safety.breakaway``, off by default like the paper's
mock-up; issue 16) holds the tube to the stage until the force reaches
``safety.breakaway_force_n``, then slides: the tube is pushed back along the stage, and the
membrane sees ``w = x - d - slip``. While it slides the force stays at the breakaway level:
the membrane moves with the same ``A_free`` as a free one (``C z' = 0`` holds ``C z`` at
whatever it is), its surface at ``w_slide = -(C A z)/(C B)``, and the slip follows
``slip = x - d - w_slide``. It never slides back by itself: once the tube would retreat from
the surface the mount holds again at the slip it reached, and the membrane follows
``x - d - slip``.

The model is integrated at the plant sub-step h with a zero-order hold on each sub-step's load
(the mean indentation over it). In contact, and linear in its load, the N sub-steps of a
control period are fused into one update, ``z <- Phi^N z + sum_j Phi^(N-1-j) Gamma load_j``:
the same result as stepping N times, at a fraction of the cost. When the fused update ends
with a negative force, or the membrane is free, the period is stepped sub-step by sub-step:
a release inside a sub-step is placed by interpolating the force linearly between its ends,
and the free motion over the rest of the sub-step interpolates ``exp(A_free h)`` (an error of
order ``(lambda h)^2``, about 1e-8 of the state for the paper's zero). A release and a return
within one control period with a positive force at its end is not resolved (the force would
have to fall by its whole value and recover within 1 ms).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg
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
    output_d: int = 1  # D of the sub-step model, N/mm (0 for the one-sided membrane)
    output_c: int = MAX_ORDER  # C
    period_a: int = MAX_ORDER * MAX_ORDER  # Phi^N, row-major
    load_gains: int = MAX_ORDER * MAX_SUBSTEPS  # column j = Phi^(N-1-j) Gamma, row-major by state
    substep_a: int = MAX_ORDER * MAX_ORDER  # Phi = exp(A h), row-major
    substep_b: int = MAX_ORDER  # Gamma, the zero-order hold's input column
    free_a: int = MAX_ORDER * MAX_ORDER  # exp(A_free h), the free membrane, row-major
    release_b: int = MAX_ORDER  # B / (C B): the direction a release removes the force along
    surface_gain: int = MAX_ORDER  # -(C A) / (C B): w_free = surface_gain . z, mm
    breakaway: int = 1  # the breakaway mount's force, N (0: none fitted)


class ContactState(NamedTuple):
    """State layout: field sizes."""

    membrane: int = MAX_ORDER  # the membrane model's states
    scratch: int = MAX_ORDER  # the update's new states, before they are copied back
    in_contact: int = 1  # 1 while the tube touches the membrane
    loads: int = MAX_SUBSTEPS  # in: the period's sub-step loads (mean indentations), mm
    ends: int = MAX_SUBSTEPS  # in: the indentation at the end of each sub-step, mm
    slip: int = 1  # how far the breakaway mount has slid back, mm
    sliding: int = 1  # 1 while it slides (the force held at the breakaway level)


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
        Whether contact can be lost (F >= 0), with a free surface once it is.
    breakaway_force_n
        The breakaway mount's force, N; 0 for none (it needs ``one_sided``).
    """

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    substep_s: float
    substeps: int = 1
    one_sided: bool = True
    breakaway_force_n: float = 0.0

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
            config.safety.breakaway_force_n if config.safety.breakaway else 0.0,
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

    def free_dynamics(self) -> NDArray[np.float64]:
        """``A_free = A - B (C A)/(C B)``: the membrane once the tube has left it.

        Returns
        -------
        numpy.ndarray
            The matrix; its eigenvalues are P_f's zeros and 0.

        Raises
        ------
        ValueError
            When ``C B = 0`` (P_f not of relative degree one).
        """
        system = self.continuous
        cb = float(system.C @ system.B)
        if cb == 0.0 or system.D != 0.0:
            raise ValueError("a free membrane surface needs P_f of relative degree one")
        return np.asarray(system.A - np.outer(system.B, system.C @ system.A) / cb)

    def free_surface(self, membrane: NDArray[np.float64]) -> float:
        """The free surface's deflection ``w_free = -(C A z)/(C B)`` for a membrane state, mm.

        Parameters
        ----------
        membrane
            The membrane model's states (the first ``order`` entries of ``membrane``).

        Returns
        -------
        float
            Where the surface stands, relative to the membrane's rest position, mm.
        """
        system = self.continuous
        z = np.asarray(membrane, dtype=float)[: system.order]
        return float(-(system.C @ system.A @ z) / (system.C @ system.B))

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
        if self.breakaway_force_n and not self.one_sided:
            raise ValueError("a breakaway mount needs the one-sided membrane")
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
        substep = np.zeros((MAX_ORDER, MAX_ORDER))
        substep[:n, :n] = system.A
        p[span(ContactParams, "substep_a")] = substep.reshape(-1)
        p[PARAMS.substep_b : PARAMS.substep_b + n] = system.B
        if self.one_sided:
            continuous = self.continuous
            cb = float(continuous.C @ continuous.B)
            free = np.zeros((MAX_ORDER, MAX_ORDER))
            free[:n, :n] = scipy.linalg.expm(self.free_dynamics() * self.substep_s)
            p[span(ContactParams, "free_a")] = free.reshape(-1)
            p[PARAMS.release_b : PARAMS.release_b + n] = continuous.B / cb
            p[PARAMS.surface_gain : PARAMS.surface_gain + n] = -(continuous.C @ continuous.A) / cb
        p[PARAMS.breakaway] = self.breakaway_force_n
        return p

    def initial_state(self, indentation: float) -> NDArray[np.float64]:
        """The membrane at rest under a constant indentation.

        Parameters
        ----------
        indentation
            ``x - d``, mm; a one-sided membrane apart from the tube (a negative indentation)
            rests unloaded and free.

        Returns
        -------
        numpy.ndarray
            :class:`ContactState`.
        """
        state = np.zeros(N_STATE)
        system = self.discrete()
        touching = indentation >= 0.0 or not self.one_sided
        if touching:
            state[STATE.membrane : STATE.membrane + system.order] = system.steady_state(indentation)
        state[STATE.in_contact] = 1.0 if touching else 0.0
        return state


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
        ``x - d``, mm (read only through ``D``, which is 0 for the one-sided membrane).
    p_at, s_at
        Where the membrane lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The force, N (0 while the tube is off a one-sided membrane).
    """
    force = p[p_at + PARAMS.output_d] * indentation
    for i in range(int(p[p_at + PARAMS.order])):
        force += p[p_at + PARAMS.output_c + i] * state[s_at + STATE.membrane + i]
    if p[p_at + PARAMS.one_sided] != 0.0:
        if state[s_at + STATE.in_contact] == 0.0:
            return 0.0
        return max(force, 0.0)
    return force


@njit(cache=True, inline="always", error_model="numpy")
def _membrane_force(
    p: NDArray[np.float64], state: NDArray[np.float64], at: int, p_at: int
) -> float:
    """``C z`` for the states stored at ``state[at:]``."""
    force = 0.0
    for i in range(int(p[p_at + PARAMS.order])):
        force += p[p_at + PARAMS.output_c + i] * state[at + i]
    return force


@njit(cache=True, inline="always", error_model="numpy")
def _free_substep(
    p: NDArray[np.float64], state: NDArray[np.float64], fraction: float, p_at: int, s_at: int
) -> float:
    """Move the membrane freely (``A_free``) from its scratch states over ``fraction`` of a
    sub-step, interpolating ``exp(A_free h)``, into its states; returns its surface, mm."""
    n = int(p[p_at + PARAMS.order])
    states = s_at + STATE.membrane
    scratch = s_at + STATE.scratch
    surface = 0.0
    for i in range(n):
        acc = 0.0
        row = p_at + PARAMS.free_a + i * MAX_ORDER
        for k in range(n):
            acc += p[row + k] * state[scratch + k]
        if fraction >= 1.0:
            state[states + i] = acc
        else:
            state[states + i] = state[scratch + i] + fraction * (acc - state[scratch + i])
    for i in range(n):
        surface += p[p_at + PARAMS.surface_gain + i] * state[states + i]
    return surface


@njit(cache=True, inline="always", error_model="numpy")
def _switch_inside(
    p: NDArray[np.float64], state: NDArray[np.float64], level: float, p_at: int, s_at: int
) -> float:
    """The force crossed ``level`` inside this sub-step: put the scratch states where it did
    (interpolating linearly between the sub-step's ends), exactly onto ``C z = level`` along
    ``B``, and return the fraction of the sub-step left."""
    n = int(p[p_at + PARAMS.order])
    states = s_at + STATE.membrane
    scratch = s_at + STATE.scratch
    force_start = _membrane_force(p, state, states, p_at)
    force_end = _membrane_force(p, state, scratch, p_at)
    span_force = force_end - force_start
    reached = (level - force_start) / span_force if span_force != 0.0 else 0.0
    reached = min(max(reached, 0.0), 1.0)
    for i in range(n):
        state[scratch + i] = state[states + i] + reached * (state[scratch + i] - state[states + i])
    residual = _membrane_force(p, state, scratch, p_at) - level
    for i in range(n):
        state[scratch + i] -= residual * p[p_at + PARAMS.release_b + i]
    return 1.0 - reached


@njit(cache=True, inline="always", error_model="numpy")
def _substeps_one_sided(
    p: NDArray[np.float64], state: NDArray[np.float64], p_at: int, s_at: int
) -> None:
    """The period sub-step by sub-step, with releases and re-contacts (one-sided membrane),
    and the breakaway mount's slides."""
    n = int(p[p_at + PARAMS.order])
    states = s_at + STATE.membrane
    scratch = s_at + STATE.scratch
    breakaway = p[p_at + PARAMS.breakaway]
    for j in range(int(p[p_at + PARAMS.substeps])):
        slip = state[s_at + STATE.slip]
        end = state[s_at + STATE.ends + j] - slip
        if state[s_at + STATE.sliding] != 0.0:
            for i in range(n):
                state[scratch + i] = state[states + i]
            surface = _free_substep(p, state, 1.0, p_at, s_at)
            if end >= surface:  # still pushed: the mount slides on
                state[s_at + STATE.slip] = slip + end - surface
            else:  # the tube backs off the surface: the mount holds again
                state[s_at + STATE.sliding] = 0.0
        elif state[s_at + STATE.in_contact] != 0.0:
            load = state[s_at + STATE.loads + j] - slip
            for i in range(n):
                acc = p[p_at + PARAMS.substep_b + i] * load
                row = p_at + PARAMS.substep_a + i * MAX_ORDER
                for k in range(n):
                    acc += p[row + k] * state[states + k]
                state[scratch + i] = acc
            force_end = _membrane_force(p, state, scratch, p_at)
            if force_end < 0.0:  # released inside this sub-step, where the force crosses 0
                _free_substep(p, state, _switch_inside(p, state, 0.0, p_at, s_at), p_at, s_at)
                state[s_at + STATE.in_contact] = 0.0
            elif breakaway > 0.0 and force_end > breakaway:  # the mount gives
                surface = _free_substep(
                    p, state, _switch_inside(p, state, breakaway, p_at, s_at), p_at, s_at
                )
                state[s_at + STATE.sliding] = 1.0
                state[s_at + STATE.slip] = slip + max(end - surface, 0.0)
            else:
                for i in range(n):
                    state[states + i] = state[scratch + i]
        else:
            for i in range(n):
                state[scratch + i] = state[states + i]
            if end >= _free_substep(p, state, 1.0, p_at, s_at):
                state[s_at + STATE.in_contact] = 1.0


@njit(cache=True, inline="always", error_model="numpy")
def contact_period(
    p: NDArray[np.float64], state: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> None:
    """Advance the membrane one control period from the sub-step loads in its state.

    Parameters
    ----------
    p, state
        Vectors holding the membrane's parameters (:class:`ContactParams`) and state
        (:class:`ContactState`, whose ``loads`` and ``ends`` the caller has written);
        ``state`` is advanced in place.
    p_at, s_at
        Where the membrane lies inside larger parameter and state vectors.
    """
    one_sided = p[p_at + PARAMS.one_sided] != 0.0
    if one_sided and (state[s_at + STATE.in_contact] == 0.0 or state[s_at + STATE.sliding] != 0.0):
        _substeps_one_sided(p, state, p_at, s_at)
        return
    n = int(p[p_at + PARAMS.order])
    substeps = int(p[p_at + PARAMS.substeps])
    states = s_at + STATE.membrane
    scratch = s_at + STATE.scratch
    loads = s_at + STATE.loads
    slip = state[s_at + STATE.slip]
    for i in range(n):
        acc = 0.0
        row = p_at + PARAMS.period_a + i * MAX_ORDER
        for k in range(n):
            acc += p[row + k] * state[states + k]
        gains = p_at + PARAMS.load_gains + i * MAX_SUBSTEPS
        for j in range(substeps):
            acc += p[gains + j] * (state[loads + j] - slip)
        state[scratch + i] = acc
    if one_sided:
        force = _membrane_force(p, state, scratch, p_at)
        breakaway = p[p_at + PARAMS.breakaway]
        if force < 0.0 or (breakaway > 0.0 and force > breakaway):
            _substeps_one_sided(p, state, p_at, s_at)  # released, or the mount gave
            return
    for i in range(n):
        state[states + i] = state[scratch + i]
