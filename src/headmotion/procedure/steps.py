"""The five-step working process of the device (Fig. 2 of the paper) as a state machine.

========================  ====  =========================================================
state                     step  what happens
========================  ====  =========================================================
IDLE                            waiting for the start request (the simulator starts at once)
STANDOFF                  (a)   hold where the support arm left the tube
SELF_TEST_FORCE           (a)   force zero (tare) and noise level, out of contact
SELF_TEST_ENCODER         (a)   move back by ``encoder_test_mm`` and return; the encoder
                                must follow
APPROACH                  (b)   toward the membrane at ``approach_speed_mm_s`` until the
                                force crosses ``touch_threshold_n``
SETTLE                    (b)   compensation engaged (the selected mode) from the touch on;
                                with ``touch_learn_s > 0`` hold ``touch_hold_force_n`` that
                                long while the estimator learns the head motion, then ramp
                                to the working force over ``touch_ramp_s``; then wait until
                                ``|F - F_ref| <= settle_band_n`` for the dwell
MYRINGOTOMY               (c)   the CR mechanism moves the cutter out, holds it for the
                                incision, and brings it back just inside the tube
INSERTION_DWELL           (d)   the force error must again stay inside the band for the dwell
INSERTION                 (d)   the force reference rises by P_fn(0) x ``insertion_depth_mm``
                                in a raised-cosine profile at the mean speed
                                ``insertion_speed_mm_s`` (the holder advances that far on
                                the nominal membrane) and is held
RELEASE                   (e)   the cutter goes fully into the holder, releasing the tube
WITHDRAW                  (e)   back at ``withdraw_speed_mm_s`` to the standoff, or to
                                ``initial_gap_mm`` behind where the tube left the membrane
                                if the head has moved back since the start
DONE                            success
PAUSED                    (c-d) see below
FAILED                          the supervisor holds the device in a safe state
========================  ====  =========================================================

**Pause rule** (steps (c) and (d)): when the supervisor reports that contact is lost or that
the force error has left the follow band (the head moves faster than the loop can follow), the
cutter goes back inside the tube and the insertion stops where it is, while compensation goes
on. When the force error has been back inside ``settle_band_n`` for ``resume_dwell_s``, the
step resumes: a myringotomy starts again from the cutter-out move, an insertion continues from
its present depth. A pause longer than ``pause_timeout_s``, or more than ``max_pauses`` pauses,
aborts the procedure, and the supervisor retracts.

**Abort rule** (steps (c) and (d)): when the device's own estimate of the relative motion, or
the measured force, leaves the success thresholds below, the procedure aborts at once and the
supervisor retracts. The pause rule above acts earlier, at the follow band.

**Success** (the paper's §2, after ref. [13]): during (c)-(d) the relative motion between the
tube and the membrane and the contact force stay within thresholds. The relative motion is the
tube's position on the membrane, ``x - d``, against where the procedure means it to be: where
it was when (c) began, plus the insertion advance. The device estimates it from the force
error through the nominal membrane, ``(F - F_ref) / P_fn(0)`` (``x - d_hat`` would carry the
Q-filter's lag); the simulator also checks the truth (:mod:`headmotion.sim.procedure`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.config import Config
from headmotion.layout import packed

IDLE = 0
STANDOFF = 1
SELF_TEST_FORCE = 2
SELF_TEST_ENCODER = 3
APPROACH = 4
SETTLE = 5
MYRINGOTOMY = 6
INSERTION_DWELL = 7
INSERTION = 8
RELEASE = 9
WITHDRAW = 10
DONE = 11
PAUSED = 12
FAILED = 13
STATE_NAMES = (
    "IDLE",
    "STANDOFF",
    "SELF_TEST_FORCE",
    "SELF_TEST_ENCODER",
    "APPROACH",
    "SETTLE",
    "MYRINGOTOMY",
    "INSERTION_DWELL",
    "INSERTION",
    "RELEASE",
    "WITHDRAW",
    "DONE",
    "PAUSED",
    "FAILED",
)
STEP_LETTERS = ("", "a", "a", "a", "b", "b", "c", "d", "d", "e", "e", "", "", "")
"""The paper's step (a)-(e) of each state; PAUSED counts as the step it interrupted."""

# a recovery's course, once the supervisor holds a safe state
RECOVERY_UNDECIDED = 0
RECOVERY_PENDING = 1
RECOVERY_DECLINED = 2
RECOVERABLE_REASONS = (10, 5)
"""A supervisor stop (REASON_SAFETY) or a settle timeout (REASON_NOT_SETTLED)."""

# how the cascade is driven
POSITION_CONTROL = 0
COMPENSATION = 1

# why a procedure ended
REASON_NONE = 0
REASON_FORCE_ZERO = 1
REASON_NOISE = 2
REASON_ENCODER = 3
REASON_NO_TOUCH = 4
REASON_NOT_SETTLED = 5
REASON_CUTTER = 6
REASON_PAUSE_TIMEOUT = 7
REASON_TOO_MANY_PAUSES = 8
REASON_TIMEOUT = 9
REASON_SAFETY = 10
REASON_CRITERIA = 11
REASONS = (
    "completed",
    "self-test: the force zero is beyond procedure.force_zero_max_n",
    "self-test: the force noise is beyond procedure.noise_max_n",
    "self-test: the encoder did not follow the test move",
    "no touch within procedure.touch_timeout_s",
    "the force error did not stay inside the band for the dwell within procedure.settle_timeout_s",
    "the cutter did not reach its position within cutter.move_timeout_s",
    "paused longer than procedure.pause_timeout_s: head motion beyond what the loop can follow",
    "paused more than procedure.max_pauses times: head motion beyond what the loop can follow",
    "not finished within procedure.timeout_s",
    "the safety supervisor stopped the procedure",
    "the relative motion or the contact force left the success thresholds during (c)-(d)",
)
"""Why a procedure ended, by reason code; a supervisor stop adds the alarms that caused it."""


class ProcedureParams(NamedTuple):
    """Parameter layout: field sizes. Times are in samples, speeds in mm per sample."""

    mode: int = 1  # the compensation mode engaged from the touch on
    auto_start: int = 1
    hold_force: int = 1  # stop at SETTLE and hold the contact force (headmotion run --hold-force)
    standoff_settle: int = 1
    self_test: int = 1
    force_zero_max: int = 1
    noise_max: int = 1
    encoder_test: int = 1
    encoder_tolerance: int = 1
    encoder_timeout: int = 1
    approach_step: int = 1
    touch_threshold: int = 1
    touch_timeout: int = 1
    touch_hold_force: int = 1  # N, held while the estimator learns the head motion
    touch_learn: int = 1  # samples of that hold (0: straight to the working force)
    touch_ramp: int = 1  # samples of the raised-cosine ramp to the working force
    desired_force: int = 1
    band: int = 1
    dwell: int = 1
    settle_timeout: int = 1
    cutter_home: int = 1
    cutter_in_tube: int = 1
    cutter_out: int = 1
    cutter_tolerance: int = 1
    cutter_timeout: int = 1
    myringotomy_dwell: int = 1
    insertion_depth: int = 1
    insertion_step: int = 1
    insertion_hold: int = 1
    stiffness: int = 1  # P_fn(0), N/mm
    withdraw_step: int = 1
    withdraw_distance: int = 1
    position_tolerance: int = 1
    resume_dwell: int = 1
    pause_timeout: int = 1
    max_pauses: int = 1
    max_recoveries: int = 1  # re-touches allowed before the incision
    recovery_wait: int = 1  # samples off the membrane before a re-touch
    relative_motion_max: int = 1
    force_min: int = 1
    force_max: int = 1
    timeout: int = 1


class ProcedureState(NamedTuple):
    """State layout: field sizes. The sample's inputs come first (the caller writes them),
    then the outputs read every sample."""

    position: int = 1  # in: the accepted encoder reading, mm
    force: int = 1  # in: the accepted force, tared, N
    cutter: int = 1  # in: the CR mechanism's reported position, mm
    pause: int = 1  # in: 1 when the supervisor reports contact lost or motion excess
    step: int = 1  # one of the states above
    control: int = 1  # out: POSITION_CONTROL or COMPENSATION
    reference: int = 1  # out: position reference in POSITION_CONTROL, mm
    setpoint: int = 1  # out: force reference in COMPENSATION, N
    offset: int = 1  # out: feed-forward of the insertion, mm
    cutter_target: int = 1  # out: CR mechanism target, mm
    reason: int = 1  # out: why the procedure ended (REASONS)
    success: int = 1  # out: 1 once DONE with the device's own criteria met
    released: int = 1  # the tube has been released
    self_test_done: int = 1  # out: 1 on the sample the self-test result is ready
    force_zero: int = 1  # self-test result, N
    noise: int = 1  # self-test result, N
    samples: int = 1  # samples in the present state
    phase: int = 1  # sub-step within the state
    phase_samples: int = 1
    dwell: int = 1  # samples the force error has been inside the band
    pauses: int = 1
    paused_from: int = 1
    resume_phase: int = 1
    progress: int = 1  # fraction of the insertion advance done
    elapsed: int = 1  # samples since the start
    sum_force: int = 1
    sum_force_sq: int = 1
    standoff: int = 1  # mm
    test_target: int = 1  # target of the encoder test, then of the withdrawal, mm
    violation: int = 1  # the device's own success criteria were broken in (c)-(d)
    start_requested: int = 1
    held: int = 1  # hold-force: the dwell has completed once
    incised: int = 1  # 1 once (c) began: no re-touch from then on
    recoveries: int = 1  # re-touches made
    recovery: int = 1  # RECOVERY_UNDECIDED, _PENDING or _DECLINED while the device is safe
    recovery_waited: int = 1  # samples waited off the membrane
    restart: int = 1  # 1: the next start is a re-touch (the clock and the count go on)


PARAMS, N_PARAMS = packed(ProcedureParams)
STATE, N_STATE = packed(ProcedureState)


@dataclass(frozen=True)
class Procedure:
    """The procedure's parameters from ``[procedure]``, ``[cutter]`` and the force loop."""

    config: Config
    mode: int
    auto_start: bool = True
    hold_force: bool = False

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector.

        Returns
        -------
        numpy.ndarray
            :class:`ProcedureParams`.
        """
        c = self.config
        pr, cutter, ts = c.procedure, c.cutter, c.simulation.control_period_s

        def samples(seconds: float) -> int:
            return max(round(seconds / ts), 1)

        values = {
            "mode": self.mode,
            "auto_start": 1.0 if self.auto_start else 0.0,
            "hold_force": 1.0 if self.hold_force else 0.0,
            "standoff_settle": samples(pr.standoff_settle_s),
            "self_test": samples(pr.self_test_s),
            "force_zero_max": pr.force_zero_max_n,
            "noise_max": pr.noise_max_n,
            "encoder_test": pr.encoder_test_mm,
            "encoder_tolerance": pr.encoder_test_tolerance_mm,
            "encoder_timeout": samples(pr.encoder_test_timeout_s),
            "approach_step": pr.approach_speed_mm_s * ts,
            "touch_threshold": pr.touch_threshold_n,
            "touch_timeout": samples(pr.touch_timeout_s),
            "touch_hold_force": pr.touch_hold_force_n,
            "touch_learn": round(pr.touch_learn_s / ts),
            "touch_ramp": samples(pr.touch_ramp_s),
            "desired_force": c.force_controller.desired_force_n,
            "band": pr.settle_band_n,
            "dwell": samples(pr.settle_dwell_s),
            "settle_timeout": samples(pr.settle_timeout_s),
            "cutter_home": cutter.home_mm,
            "cutter_in_tube": cutter.in_tube_mm,
            "cutter_out": cutter.out_mm,
            "cutter_tolerance": cutter.tolerance_mm,
            "cutter_timeout": samples(cutter.move_timeout_s),
            "myringotomy_dwell": samples(pr.myringotomy_dwell_s),
            "insertion_depth": pr.insertion_depth_mm,
            "insertion_step": pr.insertion_speed_mm_s * ts,
            "insertion_hold": samples(pr.insertion_hold_s),
            "stiffness": c.membrane.nominal_dc_stiffness_n_per_mm,
            "withdraw_step": pr.withdraw_speed_mm_s * ts,
            "withdraw_distance": pr.initial_gap_mm,
            "position_tolerance": pr.position_tolerance_mm,
            "resume_dwell": samples(pr.resume_dwell_s),
            "pause_timeout": samples(pr.pause_timeout_s),
            "max_pauses": pr.max_pauses,
            "max_recoveries": pr.max_recoveries,
            "recovery_wait": samples(pr.recovery_wait_s),
            "relative_motion_max": pr.relative_motion_max_mm,
            "force_min": pr.contact_force_min_n,
            "force_max": pr.contact_force_max_n,
            "timeout": samples(pr.timeout_s),
        }
        p = np.zeros(N_PARAMS)
        for name, value in values.items():
            p[getattr(PARAMS, name)] = value
        return p

    def initial_state(self, position: float) -> NDArray[np.float64]:
        """IDLE, holding ``position``, the cutter just inside the tube (holding it).

        Parameters
        ----------
        position
            The encoder reading at rest, mm.

        Returns
        -------
        numpy.ndarray
            :class:`ProcedureState`.
        """
        s = np.zeros(N_STATE)
        s[STATE.step] = IDLE
        s[STATE.control] = POSITION_CONTROL
        s[STATE.reference] = position
        s[STATE.standoff] = position
        s[STATE.setpoint] = self.config.force_controller.desired_force_n
        s[STATE.cutter_target] = self.config.cutter.in_tube_mm
        return s


@njit(cache=True, inline="always", error_model="numpy")
def go(s: NDArray[np.float64], step: int, s_at: int = 0) -> None:
    """Enter ``step``: its clocks and sub-phase start from zero.

    Parameters
    ----------
    s
        A vector holding the procedure's state (:class:`ProcedureState`), written.
    step
        The state entered.
    s_at
        Where the procedure lies in it.
    """
    s[s_at + STATE.step] = step
    s[s_at + STATE.samples] = 0.0
    s[s_at + STATE.phase] = 0.0
    s[s_at + STATE.phase_samples] = 0.0
    s[s_at + STATE.dwell] = 0.0


@njit(cache=True, inline="always", error_model="numpy")
def fail(s: NDArray[np.float64], reason: int, s_at: int = 0) -> None:
    """End the procedure: the supervisor takes over.

    Parameters
    ----------
    s
        A vector holding the procedure's state (:class:`ProcedureState`), written.
    reason
        Why (:data:`REASONS`).
    s_at
        Where the procedure lies in it.
    """
    go(s, FAILED, s_at)
    s[s_at + STATE.reason] = reason
    s[s_at + STATE.success] = 0.0


@njit(cache=True, inline="always", error_model="numpy")
def next_phase(s: NDArray[np.float64], s_at: int = 0) -> None:
    """Advance the sub-phase of the present state.

    Parameters
    ----------
    s
        A vector holding the procedure's state (:class:`ProcedureState`), written.
    s_at
        Where the procedure lies in it.
    """
    s[s_at + STATE.phase] += 1.0
    s[s_at + STATE.phase_samples] = 0.0


@njit(cache=True, inline="always", error_model="numpy")
def ramp(value: float, target: float, step: float) -> float:
    """``value`` moved toward ``target`` by at most ``step``.

    Parameters
    ----------
    value, target
        Where the value is and where it goes.
    step
        The largest move, >= 0.

    Returns
    -------
    float
        The moved value.
    """
    if value < target:
        return min(value + step, target)
    return max(value - step, target)


@njit(cache=True, inline="always", error_model="numpy")
def dwell_complete(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    force: float,
    needed: float,
    p_at: int = 0,
    s_at: int = 0,
) -> bool:
    """Count samples with the force error inside the band; True once ``needed`` in a row.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`).
    force
        The tared force, N.
    needed
        Samples in a row the dwell needs.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.

    Returns
    -------
    bool
        Whether the dwell is complete.
    """
    if abs(force - s[s_at + STATE.setpoint]) <= p[p_at + PARAMS.band]:
        s[s_at + STATE.dwell] += 1.0
    else:
        s[s_at + STATE.dwell] = 0.0
    return s[s_at + STATE.dwell] >= needed


@njit(cache=True, inline="always", error_model="numpy")
def cutter_at(
    p: NDArray[np.float64], s: NDArray[np.float64], cutter: float, p_at: int = 0, s_at: int = 0
) -> bool:
    """Whether the cutter has reached its target.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`).
    cutter
        The CR mechanism's reported position, mm.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.

    Returns
    -------
    bool
        Within ``cutter_tolerance`` of the target.
    """
    return abs(cutter - s[s_at + STATE.cutter_target]) <= p[p_at + PARAMS.cutter_tolerance]


@njit(cache=True, inline="always", error_model="numpy")
def in_contact_step(step: int) -> bool:
    """States with the tube on the membrane and compensation engaged, (b) to (e).

    Parameters
    ----------
    step
        A procedure state.

    Returns
    -------
    bool
        Whether the tube is on the membrane in it.
    """
    return SETTLE <= step <= RELEASE or step == PAUSED


@njit(cache=True, inline="always", error_model="numpy")
def engaged_step(step: int) -> bool:
    """States of (c)-(d), where the success criteria apply.

    Parameters
    ----------
    step
        A procedure state.

    Returns
    -------
    bool
        Whether it belongs to steps (c)-(d).
    """
    return MYRINGOTOMY <= step <= INSERTION or step == PAUSED


@compiled_loop
def procedure_step(
    p: NDArray[np.float64], s: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> None:
    """One sample of the procedure from accepted readings; writes its outputs into ``s``.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`). The caller writes the sample's inputs into the state first:
        ``position`` and ``force``, the encoder reading (mm) and the tared force (N) the
        supervisor accepted, ``cutter``, the CR mechanism's position (mm), and ``pause``, 1
        when the supervisor reports contact lost or the head moving faster than the loop can
        follow.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors (the device
        controller's).
    """
    position = s[s_at + STATE.position]
    force = s[s_at + STATE.force]
    cutter = s[s_at + STATE.cutter]
    pause_alarm = s[s_at + STATE.pause] != 0.0
    step = int(s[s_at + STATE.step])
    s[s_at + STATE.samples] += 1.0
    s[s_at + STATE.phase_samples] += 1.0
    s[s_at + STATE.self_test_done] = 0.0
    if step != IDLE and step != DONE and step != FAILED:
        s[s_at + STATE.elapsed] += 1.0
        if s[s_at + STATE.elapsed] > p[p_at + PARAMS.timeout]:
            fail(s, REASON_TIMEOUT, s_at)
            return
    elapsed = s[s_at + STATE.samples]

    if step == IDLE:
        s[s_at + STATE.control] = POSITION_CONTROL
        if p[p_at + PARAMS.auto_start] != 0.0 or s[s_at + STATE.start_requested] != 0.0:
            s[s_at + STATE.start_requested] = 0.0
            if s[s_at + STATE.restart] != 0.0:
                # a re-touch: its standoff was set by the recovery; the clock runs on
                s[s_at + STATE.restart] = 0.0
            else:
                s[s_at + STATE.standoff] = position
                s[s_at + STATE.elapsed] = 0.0
                s[s_at + STATE.recoveries] = 0.0
            s[s_at + STATE.reference] = position
            s[s_at + STATE.incised] = 0.0
            s[s_at + STATE.recovery] = RECOVERY_UNDECIDED
            s[s_at + STATE.recovery_waited] = 0.0
            s[s_at + STATE.pauses] = 0.0
            s[s_at + STATE.violation] = 0.0
            s[s_at + STATE.held] = 0.0
            s[s_at + STATE.reason] = REASON_NONE
            s[s_at + STATE.released] = 0.0
            s[s_at + STATE.offset] = 0.0
            s[s_at + STATE.progress] = 0.0
            s[s_at + STATE.setpoint] = p[p_at + PARAMS.desired_force]
            s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_in_tube]
            go(s, STANDOFF, s_at)
    elif step == STANDOFF:
        # a re-touch first moves to its standoff at the approach speed (the first start is
        # there already)
        s[s_at + STATE.reference] = ramp(
            s[s_at + STATE.reference], s[s_at + STATE.standoff], p[p_at + PARAMS.approach_step]
        )
        if s[s_at + STATE.reference] != s[s_at + STATE.standoff]:
            s[s_at + STATE.samples] = 0.0
        elif elapsed >= p[p_at + PARAMS.standoff_settle]:
            s[s_at + STATE.sum_force] = 0.0
            s[s_at + STATE.sum_force_sq] = 0.0
            go(s, SELF_TEST_FORCE, s_at)
    elif step == SELF_TEST_FORCE:
        s[s_at + STATE.sum_force] += force
        s[s_at + STATE.sum_force_sq] += force * force
        if elapsed >= p[p_at + PARAMS.self_test]:
            mean = s[s_at + STATE.sum_force] / elapsed
            variance = max(s[s_at + STATE.sum_force_sq] / elapsed - mean * mean, 0.0)
            s[s_at + STATE.force_zero] = mean
            s[s_at + STATE.noise] = np.sqrt(variance * elapsed / max(elapsed - 1.0, 1.0))
            if abs(mean) > p[p_at + PARAMS.force_zero_max]:
                fail(s, REASON_FORCE_ZERO, s_at)
            elif s[s_at + STATE.noise] > p[p_at + PARAMS.noise_max]:
                fail(s, REASON_NOISE, s_at)
            else:
                s[s_at + STATE.self_test_done] = 1.0
                s[s_at + STATE.test_target] = (
                    s[s_at + STATE.standoff] - p[p_at + PARAMS.encoder_test]
                )
                go(s, SELF_TEST_ENCODER, s_at)
    elif step == SELF_TEST_ENCODER:
        returning = s[s_at + STATE.phase] != 0.0
        target = s[s_at + STATE.standoff] if returning else s[s_at + STATE.test_target]
        s[s_at + STATE.reference] = ramp(
            s[s_at + STATE.reference], target, p[p_at + PARAMS.approach_step]
        )
        if (
            s[s_at + STATE.reference] == target
            and abs(position - target) <= p[p_at + PARAMS.encoder_tolerance]
        ):
            if not returning:
                next_phase(s, s_at)
            else:
                s[s_at + STATE.reference] = s[s_at + STATE.standoff]
                go(s, APPROACH, s_at)
        elif elapsed >= p[p_at + PARAMS.encoder_timeout]:
            fail(s, REASON_ENCODER, s_at)
    elif step == APPROACH:
        s[s_at + STATE.reference] += p[p_at + PARAMS.approach_step]
        if force > p[p_at + PARAMS.touch_threshold]:
            s[s_at + STATE.control] = COMPENSATION
            learns = p[p_at + PARAMS.touch_learn] > 0.0
            s[s_at + STATE.setpoint] = (
                p[p_at + PARAMS.touch_hold_force] if learns else p[p_at + PARAMS.desired_force]
            )
            s[s_at + STATE.offset] = 0.0
            go(s, SETTLE, s_at)
        elif elapsed >= p[p_at + PARAMS.touch_timeout]:
            fail(s, REASON_NO_TOUCH, s_at)
    elif step == SETTLE and touch_learning(p, s, p_at, s_at):
        pass  # a light force while the estimator learns the motion, then the ramp
    elif step == SETTLE or step == INSERTION_DWELL:
        if step == INSERTION_DWELL and pause_alarm:
            pause(p, s, step, p_at, s_at)
        elif dwell_complete(p, s, force, p[p_at + PARAMS.dwell], p_at, s_at):
            if step == SETTLE and p[p_at + PARAMS.hold_force] != 0.0:
                s[s_at + STATE.held] = 1.0  # holding the force is the whole task: stay
            else:
                go(s, MYRINGOTOMY if step == SETTLE else INSERTION, s_at)
        elif elapsed >= p[p_at + PARAMS.settle_timeout] and s[s_at + STATE.held] == 0.0:
            fail(s, REASON_NOT_SETTLED, s_at)
    elif step == MYRINGOTOMY:
        if pause_alarm:
            pause(p, s, step, p_at, s_at)
        else:
            myringotomy(p, s, cutter, p_at, s_at)
    elif step == INSERTION:
        if pause_alarm:
            pause(p, s, step, p_at, s_at)
        elif int(s[s_at + STATE.phase]) == 0:
            # a raised-cosine advance at the mean insertion speed: no step in the force rate
            # at either end, so the force loop does not overshoot toward the trip level
            depth = p[p_at + PARAMS.insertion_depth]
            s[s_at + STATE.progress] = min(
                s[s_at + STATE.progress] + p[p_at + PARAMS.insertion_step] / depth, 1.0
            )
            s[s_at + STATE.offset] = depth * 0.5 * (1.0 - np.cos(np.pi * s[s_at + STATE.progress]))
            s[s_at + STATE.setpoint] = (
                p[p_at + PARAMS.desired_force] + p[p_at + PARAMS.stiffness] * s[s_at + STATE.offset]
            )
            if s[s_at + STATE.progress] >= 1.0:
                next_phase(s, s_at)
        elif s[s_at + STATE.phase_samples] >= p[p_at + PARAMS.insertion_hold]:
            s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_home]
            go(s, RELEASE, s_at)
    elif step == PAUSED:
        s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_in_tube]
        if pause_alarm:  # the dwell counts only once the alarm has cleared
            s[s_at + STATE.dwell] = 0.0
        elif dwell_complete(p, s, force, p[p_at + PARAMS.resume_dwell], p_at, s_at):
            phase = s[s_at + STATE.resume_phase]
            go(s, int(s[s_at + STATE.paused_from]), s_at)
            s[s_at + STATE.phase] = phase
        elif elapsed >= p[p_at + PARAMS.pause_timeout]:
            fail(s, REASON_PAUSE_TIMEOUT, s_at)
    elif step == RELEASE:
        if cutter_at(p, s, cutter, p_at, s_at):
            s[s_at + STATE.released] = 1.0
            s[s_at + STATE.control] = POSITION_CONTROL
            s[s_at + STATE.reference] = position
            # back to the standoff, or at least the standoff gap behind the membrane: the head
            # may have moved since the start, and the standoff can lie beyond the membrane now
            s[s_at + STATE.test_target] = min(
                s[s_at + STATE.standoff], position - p[p_at + PARAMS.withdraw_distance]
            )
            go(s, WITHDRAW, s_at)
        elif elapsed >= p[p_at + PARAMS.cutter_timeout]:
            fail(s, REASON_CUTTER, s_at)
    elif step == WITHDRAW:
        target = s[s_at + STATE.test_target]
        s[s_at + STATE.reference] = ramp(
            s[s_at + STATE.reference], target, p[p_at + PARAMS.withdraw_step]
        )
        if abs(position - target) <= p[p_at + PARAMS.position_tolerance]:
            s[s_at + STATE.success] = 0.0 if s[s_at + STATE.violation] != 0.0 else 1.0
            go(s, DONE, s_at)

    step = int(s[s_at + STATE.step])
    if engaged_step(step):
        s[s_at + STATE.incised] = 1.0
        # the tube's motion on the membrane, as the nominal membrane turns the force error
        # into it; x - d_hat would carry the Q-filter's lag (50 um at 0.2 Hz, Table 1)
        relative = (force - s[s_at + STATE.setpoint]) / p[p_at + PARAMS.stiffness]
        if (
            abs(relative) > p[p_at + PARAMS.relative_motion_max]
            or force < p[p_at + PARAMS.force_min]
            or force > p[p_at + PARAMS.force_max]
        ):
            # past the pause's early warning: the incision or the insertion is compromised
            s[s_at + STATE.violation] = 1.0
            fail(s, REASON_CRITERIA, s_at)


@njit(cache=True, inline="always", error_model="numpy")
def touch_learning(
    p: NDArray[np.float64], s: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> bool:
    """SETTLE's first two phases after a light touch: hold ``touch_hold_force`` for
    ``touch_learn`` samples (phase 0), then ramp to the working force in a raised cosine
    (phase 1), with no step in the force rate at either end. True while either lasts; the
    dwell and its timeout start when it ends.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`).
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.

    Returns
    -------
    bool
        Whether the touch is still holding or ramping.
    """
    if p[p_at + PARAMS.touch_learn] <= 0.0:
        return False
    phase = int(s[s_at + STATE.phase])
    if phase == 0:
        if s[s_at + STATE.phase_samples] >= p[p_at + PARAMS.touch_learn]:
            next_phase(s, s_at)
        return True
    if phase == 1:
        hold = p[p_at + PARAMS.touch_hold_force]
        desired = p[p_at + PARAMS.desired_force]
        progress = min(s[s_at + STATE.phase_samples] / p[p_at + PARAMS.touch_ramp], 1.0)
        s[s_at + STATE.setpoint] = hold + (desired - hold) * 0.5 * (1.0 - np.cos(np.pi * progress))
        if progress >= 1.0:
            s[s_at + STATE.setpoint] = desired
            next_phase(s, s_at)
            s[s_at + STATE.samples] = 0.0  # the settle timeout counts from the working force
            s[s_at + STATE.dwell] = 0.0
        return True
    return False


@njit(cache=True, inline="always", error_model="numpy")
def myringotomy(
    p: NDArray[np.float64], s: NDArray[np.float64], cutter: float, p_at: int = 0, s_at: int = 0
) -> None:
    """Cutter out (phase 0), hold for the incision (1), back just inside the tube (2).

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`).
    cutter
        The CR mechanism's reported position, mm.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.
    """
    phase = int(s[s_at + STATE.phase])
    if phase == 0:
        s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_out]
        if cutter_at(p, s, cutter, p_at, s_at):
            next_phase(s, s_at)
        elif s[s_at + STATE.phase_samples] >= p[p_at + PARAMS.cutter_timeout]:
            fail(s, REASON_CUTTER, s_at)
    elif phase == 1:
        if s[s_at + STATE.phase_samples] >= p[p_at + PARAMS.myringotomy_dwell]:
            s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_in_tube]
            next_phase(s, s_at)
    elif cutter_at(p, s, cutter, p_at, s_at):
        go(s, INSERTION_DWELL, s_at)
    elif s[s_at + STATE.phase_samples] >= p[p_at + PARAMS.cutter_timeout]:
        fail(s, REASON_CUTTER, s_at)


@njit(cache=True, inline="always", error_model="numpy")
def pause(
    p: NDArray[np.float64], s: NDArray[np.float64], step: int, p_at: int = 0, s_at: int = 0
) -> None:
    """Interrupt a step of (c)-(d) by the pause rule, or abort past ``max_pauses``.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`).
    step
        The step interrupted.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.
    """
    s[s_at + STATE.pauses] += 1.0
    if s[s_at + STATE.pauses] > p[p_at + PARAMS.max_pauses]:
        fail(s, REASON_TOO_MANY_PAUSES, s_at)
        return
    # an insertion resumes where it stopped; a myringotomy starts again from the cutter out
    s[s_at + STATE.paused_from] = step
    phase = s[s_at + STATE.phase] if step == INSERTION else 0.0
    go(s, PAUSED, s_at)
    s[s_at + STATE.resume_phase] = phase
    s[s_at + STATE.cutter_target] = p[p_at + PARAMS.cutter_in_tube]


@njit(cache=True, inline="always", error_model="numpy")
def recovery_due(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    cause_recoverable: bool,
    off_membrane: bool,
    p_at: int = 0,
    s_at: int = 0,
) -> bool:
    """While the supervisor retracts: whether it is time to re-arm and touch again.

    A recovery is decided once, on the first sample of the safe state: only before the
    incision, within ``max_recoveries``, for a supervisor stop or a settle timeout, and only
    when the caller finds the cause recoverable (the force trip or the procedure's own abort,
    nothing of the sensors, the encoder, the timing or the drive). It then waits
    ``recovery_wait`` samples off the membrane, counted only while the retract is done and
    the force is known and below contact. After the incision there is no re-entry.

    Parameters
    ----------
    p, s
        Vectors holding the procedure's parameters (:class:`ProcedureParams`) and state
        (:class:`ProcedureState`); the recovery's fields are updated.
    cause_recoverable
        Whether every trip latched since arming is one a re-touch may follow.
    off_membrane
        The retract has reached its target and the force is known and below contact.
    p_at, s_at
        Where the procedure lies inside larger parameter and state vectors.

    Returns
    -------
    bool
        True on the sample the device should re-arm.
    """
    course = s[s_at + STATE.recovery]
    if course == RECOVERY_UNDECIDED:
        reason = int(s[s_at + STATE.reason])
        allowed = (
            s[s_at + STATE.incised] == 0.0
            and s[s_at + STATE.recoveries] < p[p_at + PARAMS.max_recoveries]
            and (reason == REASON_SAFETY or reason == REASON_NOT_SETTLED)  # RECOVERABLE_REASONS
        )
        course = RECOVERY_PENDING if allowed else RECOVERY_DECLINED
        s[s_at + STATE.recovery_waited] = 0.0
    if course == RECOVERY_PENDING and not cause_recoverable:
        course = RECOVERY_DECLINED  # a fault of its own came on top: stay safe
    s[s_at + STATE.recovery] = course
    if course != RECOVERY_PENDING:
        return False
    if not off_membrane:
        s[s_at + STATE.recovery_waited] = 0.0
        return False
    s[s_at + STATE.recovery_waited] += 1.0
    return s[s_at + STATE.recovery_waited] >= p[p_at + PARAMS.recovery_wait]


@njit(cache=True, inline="always", error_model="numpy")
def restart(s: NDArray[np.float64], position: float, standoff: float, s_at: int = 0) -> None:
    """Start a re-touch from IDLE: its standoff, the count, the clock running on.

    Parameters
    ----------
    s
        A vector holding the procedure's state (:class:`ProcedureState`), written.
    position
        The stage's position now, mm: the reference starts there.
    standoff
        Where the re-touch's self-test and approach start, mm.
    s_at
        Where the procedure lies in it.
    """
    s[s_at + STATE.recoveries] += 1.0
    s[s_at + STATE.restart] = 1.0
    s[s_at + STATE.start_requested] = 1.0
    s[s_at + STATE.standoff] = standoff
    s[s_at + STATE.control] = POSITION_CONTROL
    s[s_at + STATE.reference] = position
    go(s, IDLE, s_at)
