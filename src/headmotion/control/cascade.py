"""The force/position cascade of Fig. 3 and its modes.

Every sample:

1. the DOB estimates the head motion, ``d_hat = Q x - Q P_fn^-1 F`` (it runs in every mode, so
   its estimate is always available and a mode switch starts from a settled observer);
2. the position reference is
   * ``none``: the stage is held where it was at the start (no force control),
   * ``force``: ``x_ref = C_f (F_ref - F)``,
   * ``force+dob``: ``x_ref = C_f (F_ref - F) + d_hat``;
   the force controller's output is limited to the stage travel, with anti-windup;
3. the composite motion controller turns ``x_ref - x`` into the stage command.

:func:`cascade_step` is the one per-sample function used by the simulator and the runtime. The
blocks are addressed by offsets into one parameter and one state vector rather than by array
views, so a sample does no reference counting.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import dob, motion, pid
from headmotion.control.dob import DisturbanceObserver
from headmotion.control.motion import MotionController
from headmotion.control.pid import PIDF
from headmotion.layout import packed, span


class Mode(enum.IntEnum):
    """Compensation modes of the cascade."""

    NONE = 0
    FORCE = 1
    FORCE_DOB = 2

    @property
    def label(self) -> str:
        """The name used on the command line and in outputs."""
        return MODE_LABELS[self]

    @classmethod
    def parse(cls, text: str) -> Mode:
        """A mode from its label (``none``, ``force`` or ``force+dob``)."""
        for mode, label in MODE_LABELS.items():
            if text == label:
                return mode
        raise ValueError(text)


MODE_LABELS = {Mode.NONE: "none", Mode.FORCE: "force", Mode.FORCE_DOB: "force+dob"}


class CascadeParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    desired_force: int = 1  # N, the configured contact force
    motion: int = motion.N_PARAMS
    force: int = pid.N_PARAMS
    dob: int = dob.N_PARAMS


class CascadeState(NamedTuple):
    """State layout: field sizes. The first slots are inputs and outputs of a sample."""

    disturbance_estimate: int = 1  # out: d_hat, mm
    position_reference: int = 1  # out: x_ref, mm
    hold_position: int = 1  # in: x_ref of mode none (held stage, or a procedure's ramp), mm
    force_setpoint: int = 1  # in: F_ref of the force modes, N
    reference_offset: int = 1  # in: feed-forward added to x_ref in the force modes, mm
    motion: int = motion.N_STATE
    force: int = pid.N_STATE
    dob: int = dob.N_STATE


PARAMS, N_PARAMS = packed(CascadeParams)
STATE, N_STATE = packed(CascadeState)


@dataclass(frozen=True)
class Cascade:
    """The whole device controller: force PIDF, DOB and composite motion controller."""

    motion_controller: MotionController
    force_controller: PIDF
    observer: DisturbanceObserver
    desired_force: float

    @classmethod
    def from_config(cls, config: Config) -> Cascade:
        """The cascade of ``config``."""
        force = config.force_controller
        return cls(
            motion_controller=MotionController.from_config(config),
            force_controller=PIDF(
                kp=force.kp_mm_per_n,
                ki=force.ki_mm_per_n_s,
                kd=force.kd_mm_s_per_n,
                tf=force.derivative_filter_s,
                ts=config.simulation.control_period_s,
                out_min=config.stage.travel_min_mm,
                out_max=config.stage.travel_max_mm,
            ),
            observer=DisturbanceObserver.from_config(config),
            desired_force=force.desired_force_n,
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`cascade_step`."""
        p = np.zeros(N_PARAMS)
        p[PARAMS.desired_force] = self.desired_force
        p[span(CascadeParams, "motion")] = self.motion_controller.params()
        p[span(CascadeParams, "force")] = self.force_controller.params()
        p[span(CascadeParams, "dob")] = self.observer.params()
        return p

    def initial_state(self, mode: Mode, position: float, force: float) -> NDArray[np.float64]:
        """The controller in equilibrium with the stage at rest at ``position`` (mm) reading
        ``force`` (N), the force error zero and the DOB settled.
        """
        state = np.zeros(N_STATE)
        estimate = self.observer.steady_estimate(position, force)
        feedforward = estimate if mode == Mode.FORCE_DOB else 0.0
        error = self.desired_force - force
        state[STATE.disturbance_estimate] = estimate
        state[STATE.position_reference] = position
        state[STATE.hold_position] = position
        state[STATE.force_setpoint] = self.desired_force
        state[span(CascadeState, "motion")] = self.motion_controller.initial_state(position)
        state[span(CascadeState, "force")] = self.force_controller.initial_state(
            output=position - feedforward, error=error
        )
        state[span(CascadeState, "dob")] = self.observer.initial_state(position, force)
        return state


class CascadeController:
    """The cascade with its state bound: the one-line per-sample call of the runtime path.

    Parameters and state are plain arrays created once; :meth:`step` only calls the compiled
    :func:`cascade_step`, so a sample allocates nothing beyond the returned float.

    Examples
    --------
    >>> from headmotion.config import load_config
    >>> controller = CascadeController(load_config(), Mode.FORCE_DOB, position=0.0212, force=0.04)
    >>> command = controller.step(0.0212, 0.04)
    """

    def __init__(self, config: Config, mode: Mode, position: float, force: float) -> None:
        cascade = Cascade.from_config(config)
        self.mode = int(mode)
        self.params = cascade.params()
        self.state = cascade.initial_state(mode, position, force)

    def step(self, position: float, force: float) -> float:
        """One sample from the encoder (mm) and force (N) readings: the stage command in V."""
        return float(cascade_step(self.params, self.state, position, force, self.mode))

    @property
    def disturbance_estimate(self) -> float:
        """The latest DOB estimate d_hat, mm."""
        return float(self.state[STATE.disturbance_estimate])

    @property
    def position_reference(self) -> float:
        """The latest position reference x_ref, mm."""
        return float(self.state[STATE.position_reference])


@njit(cache=True, inline="always", error_model="numpy")
def cascade_step(
    p: NDArray[np.float64], state: NDArray[np.float64], position: float, force: float, mode: int
) -> float:
    """One controller sample from the encoder and force readings: the stage command in V.

    The disturbance estimate and the position reference are left in ``state`` for logging.
    """
    estimate = dob.dob_step(p, state, position, force, PARAMS.dob, STATE.dob)
    if mode == 0:
        reference = state[STATE.hold_position]
    else:
        feedforward = estimate if mode == 2 else 0.0
        reference = pid.pid_step(
            p,
            state,
            state[STATE.force_setpoint] - force,
            feedforward + state[STATE.reference_offset],
            PARAMS.force,
            STATE.force,
        )
    command = motion.motion_step(p, state, reference, position, PARAMS.motion, STATE.motion)
    state[STATE.disturbance_estimate] = estimate
    state[STATE.position_reference] = reference
    return command


@njit(cache=True, inline="always", error_model="numpy")
def engage_force_control(
    p: NDArray[np.float64], state: NDArray[np.float64], force: float, mode: int
) -> None:
    """Switch from mode none to a force mode without a bump in x_ref.

    The force controller's integral is set so that, for the current force error, its output
    equals the position reference the stage is following now; its derivative starts at rest.
    """
    feedforward = state[STATE.reference_offset]
    if mode == 2:
        feedforward += state[STATE.disturbance_estimate]
    error = state[STATE.force_setpoint] - force
    at = STATE.force
    ki = p[PARAMS.force + pid.KI]
    proportional = p[PARAMS.force + pid.KP] * error
    state[at + pid.INTEGRAL] = (state[STATE.position_reference] - feedforward - proportional) / ki
    state[at + pid.DERIVATIVE] = 0.0
    state[at + pid.PREV_ERROR] = error


@njit(cache=True, inline="always", error_model="numpy")
def engage_position_control(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    reference: float,
    position: float,
    rebase: bool,
) -> None:
    """Switch to mode none, tracking ``reference`` from now on, without a derivative kick.

    With ``rebase`` (the encoder reading jumped), the motion controller's velocity estimate
    also restarts from ``position``, so the jump is not taken for a motion.
    """
    state[STATE.hold_position] = reference
    at = STATE.motion
    state[at + motion.PREV_ERROR] = reference - position
    state[at + motion.RATE] = 0.0
    if rebase:
        state[at + motion.PREV_POSITION] = position
        state[at + motion.VELOCITY] = 0.0
