"""The force/position cascade of Fig. 3 and its modes.

Every sample:

1. the estimator estimates the head motion, ``d_hat = E_x x - E_F F`` (the paper's DOB:
   ``Q x - Q P_fn^-1 F``); it runs in every mode, so its estimate is always available and a
   mode switch starts from a settled observer;
2. the position reference is
   * ``none``: the stage is held where it was at the start (no force control),
   * ``force``: ``x_ref = C_f (F_ref - F)``,
   * the compensating modes (``force+dob`` and ours, :mod:`headmotion.control.compensators`):
     ``x_ref = C_f (F_ref - F) + H d_hat`` (+ the adaptive canceller's output), with
     ``H = 1`` in ``force+dob``;
   the force controller's output is limited to the stage travel, with anti-windup;
3. the composite motion controller turns ``x_ref - x`` into the stage command.

:func:`cascade_step` is the one per-sample function used by the simulator and the runtime. The
blocks are addressed by offsets into one parameter and one state vector rather than by array
views, so a sample does no reference counting; the cascade itself takes base offsets, so the
device controller can nest it in its own vectors.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import control as ct
import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import dob, learning, motion, pid
from headmotion.control.compensators import (
    IDENTITY,
    KalmanDesign,
    LinearEstimator,
    Rational,
    binomial_q,
    motion_inverse,
    q_estimator,
)
from headmotion.control.dob import DisturbanceObserver
from headmotion.control.learning import AdaptiveCanceller
from headmotion.control.motion import MotionController
from headmotion.control.pid import PIDF
from headmotion.layout import packed, span
from headmotion.lti import (
    MAX_ORDER,
    N_FILTER_PARAMS,
    N_FILTER_STATE,
    DigitalFilter,
    StateSpace,
    filter_dc_gain,
    filter_step,
)


class Mode(enum.IntEnum):
    """Compensation modes of the cascade (see :mod:`headmotion.control.compensators`)."""

    NONE = 0
    FORCE = 1
    FORCE_DOB = 2
    FORCE_DOB3 = 3
    FORCE_DOB3_LEAD = 4
    FORCE_KALMAN = 5
    FORCE_LEARNING = 6

    @property
    def label(self) -> str:
        """The name used on the command line and in outputs."""
        return MODE_LABELS[self]

    @property
    def compensates(self) -> bool:
        """Whether the mode feeds a head-motion estimate forward (every mode past ``force``)."""
        return self >= Mode.FORCE_DOB

    @classmethod
    def parse(cls, text: str) -> Mode:
        """A mode from its label (``none``, ``force``, ``force+dob``, ...).

        Parameters
        ----------
        text
            The label.

        Returns
        -------
        Mode
            The mode.

        Raises
        ------
        ValueError
            When ``text`` is no mode's label.
        """
        for mode, label in MODE_LABELS.items():
            if text == label:
                return mode
        raise ValueError(text)


MODE_LABELS = {
    Mode.NONE: "none",
    Mode.FORCE: "force",
    Mode.FORCE_DOB: "force+dob",
    Mode.FORCE_DOB3: "force+dob3",
    Mode.FORCE_DOB3_LEAD: "force+dob3+lead",
    Mode.FORCE_KALMAN: "force+kf",
    Mode.FORCE_LEARNING: "force+dob3+lead+afc",
}
PAPER_MODES = (Mode.NONE, Mode.FORCE, Mode.FORCE_DOB)
"""The modes of the paper; the others are ours (docs/compensators.md)."""
LEAD_MODES = (Mode.FORCE_DOB3_LEAD, Mode.FORCE_KALMAN, Mode.FORCE_LEARNING)
"""The modes whose feed-forward H is the inverse of the motion loop."""

POSITION_ONLY = int(Mode.NONE)
"""``mode`` of :func:`cascade_step` without force control: the stage holds its reference."""
FIRST_COMPENSATING = int(Mode.FORCE_DOB)
"""``mode`` from which on :func:`cascade_step` feeds the head-motion estimate forward (as
:attr:`Mode.compensates` says)."""


class CascadeParams(NamedTuple):
    """Parameter layout: field sizes (see :mod:`headmotion.layout`)."""

    desired_force: int = 1  # N, the configured contact force
    contact_threshold: int = 1  # N; below it the feed-forward coasts (0: never, the paper's)
    seek_step: int = 1  # mm per sample the feed-forward advances while contact is lost
    motion: int = motion.N_PARAMS
    force: int = pid.N_PARAMS
    dob: int = dob.N_PARAMS  # the head-motion estimator: E_x and E_F (the DOB's Q and Q/P_fn)
    feedforward: int = N_FILTER_PARAMS  # H, on the estimate
    learning: int = learning.N_PARAMS  # the adaptive canceller (enabled in force+dob3+lead+afc)
    # the filters' states settled at a unit constant input (E_x, E_F, H), for a re-settle at
    # the touch; all zero in the paper's modes, which do not re-settle
    settle_position: int = MAX_ORDER
    settle_force: int = MAX_ORDER
    settle_feedforward: int = MAX_ORDER
    resettle: int = 1
    blend_step: int = 1  # per sample, of the feed-forward's fade-in after the touch
    indentation_floor: int = 1  # mm; our modes keep x_ref this far past the estimate (0: off)


class CascadeState(NamedTuple):
    """State layout: field sizes. The first slots are inputs and outputs of a sample."""

    disturbance_estimate: int = 1  # out: d_hat, mm
    position_reference: int = 1  # out: x_ref, mm
    hold_position: int = 1  # in: x_ref of mode none (held stage, or a procedure's ramp), mm
    force_setpoint: int = 1  # in: F_ref of the force modes, N
    reference_offset: int = 1  # in: feed-forward added to x_ref in the force modes, mm
    motion: int = motion.N_STATE
    feedforward_output: int = 1  # out: H d_hat, mm
    learned_output: int = 1  # out: the adaptive canceller's feed-forward, mm
    held_estimate: int = 1  # the estimate fed forward (seeking while contact is lost), mm
    contact_lost: int = 1  # 1 while the measured force is below the contact threshold
    blend: int = 1  # 0..1, the share of the feed-forward's change since the touch applied
    engaged_feedforward: int = 1  # the feed-forward at the touch, mm
    since_regain: int = 1  # 0..1, how far the estimate has settled since contact came back
    force: int = pid.N_STATE
    dob: int = dob.N_STATE
    feedforward: int = N_FILTER_STATE
    learning: int = learning.N_STATE


PARAMS, N_PARAMS = packed(CascadeParams)
STATE, N_STATE = packed(CascadeState)


def estimator_for(config: Config, mode: Mode) -> DisturbanceObserver | LinearEstimator:
    """The head-motion estimator of ``mode`` (the paper's DOB for the paper's modes).

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode.

    Returns
    -------
    DisturbanceObserver or LinearEstimator
        The estimator ``d_hat = E_x x - E_F F``.
    """
    if mode in (Mode.FORCE_DOB3, Mode.FORCE_DOB3_LEAD, Mode.FORCE_LEARNING):
        return q_estimator(config, binomial_q(config.compensators.binomial_frequency_hz))
    if mode == Mode.FORCE_KALMAN:
        return KalmanDesign.from_config(config).estimator(config)
    return DisturbanceObserver.from_config(config)


def feedforward_for(
    config: Config, mode: Mode, motion_loop: ct.TransferFunction | None = None
) -> Rational:
    """H(s) of ``mode``: the inverse of the motion loop G_m for the lead modes, else 1.

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode.
    motion_loop
        G_m, if the caller has it (the loop analysis); else it is built here, by
        :func:`~headmotion.control.motion.motion_loop`, from the stage's and the motion
        controller's own transfer functions.

    Returns
    -------
    Rational
        H(s) as (numerator, denominator) coefficients.
    """
    if mode not in LEAD_MODES:
        return IDENTITY
    if motion_loop is None:
        motion_loop = motion.motion_loop(config)
    return motion_inverse(motion_loop, config.compensators.lead_rolloff_hz)


@dataclass(frozen=True)
class Cascade:
    """The whole device controller: force PIDF, head-motion estimator, its feed-forward and
    the composite motion controller, for one compensation mode."""

    motion_controller: MotionController
    force_controller: PIDF
    observer: DisturbanceObserver | LinearEstimator
    feedforward: Rational
    canceller: AdaptiveCanceller | None
    desired_force: float
    contact_threshold: float = 0.0
    seek_speed: float = 0.0
    engage_s: float = 0.0
    indentation_floor: float = 0.0

    @classmethod
    def from_config(
        cls,
        config: Config,
        mode: Mode = Mode.FORCE_DOB,
        motion_loop: ct.TransferFunction | None = None,
    ) -> Cascade:
        """The cascade of ``config`` with the estimator and feed-forward of ``mode``.

        Parameters
        ----------
        config
            The configuration.
        mode
            The compensation mode.
        motion_loop
            G_m, when the caller has built it.

        Returns
        -------
        Cascade
            The controller's blocks.
        """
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
            observer=estimator_for(config, mode),
            feedforward=feedforward_for(config, mode, motion_loop),
            canceller=(
                AdaptiveCanceller.from_config(config) if mode == Mode.FORCE_LEARNING else None
            ),
            desired_force=force.desired_force_n,
            contact_threshold=(
                0.0 if mode in PAPER_MODES else config.compensators.contact_threshold_n
            ),
            seek_speed=config.compensators.seek_speed_mm_s,
            engage_s=config.compensators.engage_s,
            indentation_floor=config.compensators.indentation_floor_mm,
        )

    def feedforward_filter(self) -> DigitalFilter:
        """H at the control rate (Tustin, as the estimator).

        Returns
        -------
        DigitalFilter
            The discrete H.
        """
        if self.feedforward == IDENTITY:
            return DigitalFilter(np.ones(1), np.ones(1))
        ts = self.force_controller.ts
        return DigitalFilter.from_state_space(
            StateSpace.from_tf(list(self.feedforward[0]), list(self.feedforward[1])).discretize(
                ts, "tustin"
            )
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`cascade_step`.

        Returns
        -------
        numpy.ndarray
            :class:`CascadeParams`.
        """
        p = np.zeros(N_PARAMS)
        p[PARAMS.desired_force] = self.desired_force
        p[PARAMS.contact_threshold] = self.contact_threshold
        p[PARAMS.seek_step] = self.seek_speed * self.force_controller.ts
        p[span(CascadeParams, "motion")] = self.motion_controller.params()
        p[span(CascadeParams, "force")] = self.force_controller.params()
        p[span(CascadeParams, "dob")] = self.observer.params()
        p[span(CascadeParams, "feedforward")] = self.feedforward_filter().packed()
        if self.canceller is not None:
            p[span(CascadeParams, "learning")] = self.canceller.params()
        if self.contact_threshold > 0.0:  # our modes
            unit = self.observer.initial_state(1.0, 1.0)
            p[span(CascadeParams, "settle_position")] = unit[:MAX_ORDER]
            p[span(CascadeParams, "settle_force")] = unit[MAX_ORDER:]
            p[span(CascadeParams, "settle_feedforward")] = self.feedforward_filter().steady_state(
                1.0
            )
            p[PARAMS.resettle] = 1.0
            p[PARAMS.blend_step] = self.force_controller.ts / max(self.engage_s, 1e-9)
            p[PARAMS.indentation_floor] = self.indentation_floor
        return p

    def initial_state(self, mode: Mode, position: float, force: float) -> NDArray[np.float64]:
        """The controller in equilibrium with the stage at rest, the force error zero and the
        estimator settled.

        Parameters
        ----------
        mode
            The mode the state is for (the feed-forward is settled only in a compensating one).
        position, force
            The encoder (mm) and force (N) readings at rest.

        Returns
        -------
        numpy.ndarray
            :class:`CascadeState`.
        """
        state = np.zeros(N_STATE)
        estimate = self.observer.steady_estimate(position, force)
        feedforward = estimate if mode.compensates else 0.0
        error = self.desired_force - force
        state[STATE.disturbance_estimate] = estimate
        state[STATE.feedforward_output] = estimate
        state[STATE.held_estimate] = estimate
        state[STATE.blend] = 1.0
        state[STATE.since_regain] = 1.0
        state[STATE.position_reference] = position
        state[STATE.hold_position] = position
        state[STATE.force_setpoint] = self.desired_force
        state[span(CascadeState, "motion")] = self.motion_controller.initial_state(position)
        state[span(CascadeState, "force")] = self.force_controller.initial_state(
            output=position - feedforward, error=error
        )
        state[span(CascadeState, "dob")] = self.observer.initial_state(position, force)
        state[span(CascadeState, "feedforward")] = self.feedforward_filter().steady_state(estimate)
        if self.canceller is not None:
            state[span(CascadeState, "learning")] = self.canceller.initial_state(estimate)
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
        cascade = Cascade.from_config(config, mode)
        self.mode = int(mode)
        self.params = cascade.params()
        self.state = cascade.initial_state(mode, position, force)

    def step(self, position: float, force: float) -> float:
        """One sample from the readings: the stage command.

        Parameters
        ----------
        position, force
            The encoder (mm) and force (N) readings.

        Returns
        -------
        float
            The command, V.
        """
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
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    position: float,
    force: float,
    mode: int,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """One controller sample from the encoder and force readings: the stage command in V.

    Parameters
    ----------
    p, state
        Vectors holding the cascade's parameters (:class:`CascadeParams`) and state
        (:class:`CascadeState`); ``state`` is advanced in place, and the disturbance estimate
        and the position reference are left in it for logging.
    position, force
        The encoder (mm) and force (N) readings.
    mode
        The compensation mode (:class:`Mode`, as an int).
    p_at, s_at
        Where the cascade lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The command, V.
    """
    P, S = PARAMS, STATE
    compensating = mode >= FIRST_COMPENSATING
    force_integral = s_at + S.force + pid.STATE.integral
    force_ki = p_at + P.force + pid.PARAMS.ki
    estimate = dob.dob_step(p, state, position, force, p_at + P.dob, s_at + S.dob)
    # Out of contact the force says nothing about the head: the estimate then follows the
    # stage (F = 0), and feeding it forward would close a loop of gain ~1 around the stage.
    # Our modes hold the last estimate in contact instead, and move it toward the membrane at
    # a bounded speed until the force is back: a seek at a known speed, not a chase.
    threshold = p[p_at + P.contact_threshold]
    lost = compensating and threshold > 0.0 and not force >= threshold
    regained = not lost and state[s_at + S.contact_lost] != 0.0
    state[s_at + S.contact_lost] = 1.0 if lost else 0.0
    if not lost:
        state[s_at + S.held_estimate] = estimate
    else:
        state[s_at + S.held_estimate] += p[p_at + P.seek_step]
    previous_feedforward = state[s_at + S.feedforward_output]
    # the feed-forward and the canceller run in every mode, so a switch finds them settled
    feedforward = filter_step(
        p, state, state[s_at + S.held_estimate], p_at + P.feedforward, s_at + S.feedforward
    )
    error = state[s_at + S.force_setpoint] - force
    if regained:
        # bumpless: the force integral takes the step between the held and the live estimate
        state[force_integral] -= (feedforward - previous_feedforward) / p[force_ki]
        state[s_at + S.since_regain] = 0.0
    elif state[s_at + S.since_regain] < 1.0:
        state[s_at + S.since_regain] = min(
            1.0, state[s_at + S.since_regain] + p[p_at + P.blend_step]
        )
    # the canceller learns only from a force error it can act on: compensating, in contact
    learning_error = error if compensating and not lost else math.nan
    learned = learning.afc_step(
        p, state, estimate, learning_error, p_at + P.learning, s_at + S.learning
    )
    if mode == POSITION_ONLY:
        reference = state[s_at + S.hold_position]
    else:
        offset = state[s_at + S.reference_offset]
        if compensating:
            if state[s_at + S.blend] >= 1.0:
                offset += feedforward + learned
            else:  # fading in after the touch (our modes)
                engaged = state[s_at + S.engaged_feedforward]
                offset += engaged + state[s_at + S.blend] * (feedforward - engaged) + learned
                state[s_at + S.blend] = min(1.0, state[s_at + S.blend] + p[p_at + P.blend_step])
        integral = state[force_integral]
        reference = pid.pid_step(p, state, error, offset, p_at + P.force, s_at + S.force)
        floor = p[p_at + P.indentation_floor]
        if compensating and floor > 0.0 and not lost and state[s_at + S.since_regain] >= 1.0:
            # never withdraw past the estimated membrane (the whole feed-forward, not its
            # faded-in share): the force falls as fast as the viscoelastic membrane relaxes,
            # not by a separation. Not for engage_s after a lost contact came back: the
            # estimate then still lags a membrane that is moving, and a floor on it would
            # press the stage into the membrane.
            membrane = state[s_at + S.reference_offset] + feedforward + learned
            reference, kept = pid.limit_with_antiwindup(
                reference,
                p[force_ki],
                integral,
                state[force_integral],
                membrane + floor,
                math.inf,
            )
            state[force_integral] = kept
    command = motion.motion_step(p, state, reference, position, p_at + P.motion, s_at + S.motion)
    state[s_at + S.disturbance_estimate] = estimate
    state[s_at + S.feedforward_output] = feedforward
    state[s_at + S.learned_output] = learned
    state[s_at + S.position_reference] = reference
    return command


@njit(cache=True, inline="always", error_model="numpy")
def settle_estimator(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    position: float,
    force: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """Put the estimator and the feed-forward filter in equilibrium with constant readings.

    Parameters
    ----------
    p, state
        The cascade's vectors (:class:`CascadeParams`, :class:`CascadeState`); ``state`` is
        written.
    position, force
        The constant encoder (mm) and force (N) readings.
    p_at, s_at
        Where the cascade lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The settled estimate ``E_x(0) x - E_F(0) F``, mm.
    """
    P, S = PARAMS, STATE
    q_filter = s_at + S.dob + dob.STATE.q_filter
    q_inverse = s_at + S.dob + dob.STATE.q_inverse
    for i in range(MAX_ORDER):
        state[q_filter + i] = p[p_at + P.settle_position + i] * position
        state[q_inverse + i] = p[p_at + P.settle_force + i] * force
    estimate = (
        filter_dc_gain(p, p_at + P.dob + dob.PARAMS.q_filter) * position
        - filter_dc_gain(p, p_at + P.dob + dob.PARAMS.q_inverse) * force
    )
    for i in range(MAX_ORDER):
        state[s_at + S.feedforward + i] = p[p_at + P.settle_feedforward + i] * estimate
    return estimate


@njit(cache=True, inline="always", error_model="numpy")
def engage_force_control(
    p: NDArray[np.float64],
    state: NDArray[np.float64],
    force: float,
    mode: int,
    p_at: int = 0,
    s_at: int = 0,
) -> None:
    """Switch from position control to a force mode without a bump in x_ref.

    The force controller's integral is set so that, for the current force error, its output
    equals the position reference the stage is following now; its derivative starts at rest.

    Parameters
    ----------
    p, state
        The cascade's vectors (:class:`CascadeParams`, :class:`CascadeState`); ``state`` is
        written.
    force
        The force reading, N.
    mode
        The force mode engaged (:class:`Mode`, as an int).
    p_at, s_at
        Where the cascade lies inside larger parameter and state vectors.
    """
    P, S = PARAMS, STATE
    if p[p_at + P.resettle] != 0.0:
        # our modes start from an estimator settled on the contact as it is now, so the
        # approach's history (a moving stage, no force) leaves no transient in the estimate
        position = state[s_at + S.motion + motion.STATE.previous_position]
        estimate = settle_estimator(p, state, position, force, p_at, s_at)
        state[s_at + S.disturbance_estimate] = estimate
        state[s_at + S.held_estimate] = estimate
        state[s_at + S.feedforward_output] = estimate
        # and fade the feed-forward in: the touch's transient is the force loop's alone
        state[s_at + S.engaged_feedforward] = estimate
        state[s_at + S.blend] = 0.0
        state[s_at + S.since_regain] = 1.0  # a touch is not a regain: the estimate is settled
    feedforward = state[s_at + S.reference_offset]
    if mode >= FIRST_COMPENSATING:
        feedforward += state[s_at + S.feedforward_output] + state[s_at + S.learned_output]
    error = state[s_at + S.force_setpoint] - force
    at = s_at + S.force
    ki = p[p_at + P.force + pid.PARAMS.ki]
    proportional = p[p_at + P.force + pid.PARAMS.kp] * error
    state[at + pid.STATE.integral] = (
        state[s_at + S.position_reference] - feedforward - proportional
    ) / ki
    state[at + pid.STATE.derivative] = 0.0
    state[at + pid.STATE.previous_error] = error


@njit(cache=True, inline="always", error_model="numpy")
def engage_position_control(
    state: NDArray[np.float64],
    reference: float,
    position: float,
    rebase: bool,
    s_at: int = 0,
) -> None:
    """Switch to position control, tracking ``reference`` from now on, without a derivative
    kick.

    Parameters
    ----------
    state
        The cascade's state (:class:`CascadeState`), written.
    reference
        The position reference to track, mm.
    position
        The encoder reading, mm.
    rebase
        Whether the encoder reading jumped: the motion controller's velocity estimate then
        also restarts from ``position``, so the jump is not taken for a motion.
    s_at
        Where the cascade lies inside a larger state vector.
    """
    M = motion.STATE
    state[s_at + STATE.hold_position] = reference
    at = s_at + STATE.motion
    state[at + M.previous_error] = reference - position
    state[at + M.rate] = 0.0
    if rebase:
        state[at + M.previous_position] = position
        state[at + M.velocity] = 0.0
