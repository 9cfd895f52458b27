"""The device controller: supervisor, procedure and cascade as one per-sample function.

:func:`controller_sample` is what runs on the device every control period, in the simulator,
the fault campaign and the runtime alike:

1. the supervisor screens the sample (timing, encoder, force) and watches the loop;
2. operator requests are taken (HOLD, RETRACT, re-arm, start);
3. a trip moves the supervisor to the safe state its one rule chooses;
4. while ARMED and the sample was accepted, the procedure advances and sets the cascade's
   inputs; the cascade (force PIDF, DOB, motion controller) computes the command;
   a rejected sample holds the previous command and never reaches the controller;
5. in HOLD and RETRACT the cascade tracks the safe state's position reference; in DISABLE the
   command is 0 and the drive off;
6. the supervisor guards the command (saturation, stall) before it goes out.

The blocks keep their own parameter and state vectors (:class:`ControllerArrays`), so this
function allocates nothing and never raises, whatever the readings.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import cascade
from headmotion.control.cascade import Cascade, Mode
from headmotion.errors import UserError
from headmotion.layout import packed
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.steps import Procedure
from headmotion.procedure.supervisor import Supervisor


class GlueState(NamedTuple):
    """State of the glue between the blocks: field sizes. The first fields are outputs."""

    command: int = 1  # out: stage command, V
    cutter_target: int = 1  # out: CR mechanism target, mm
    enable: int = 1  # out: 1 while the stage drive is enabled
    accepted: int = 1  # out: 1 when this sample reached the controller
    alarms: int = 1  # out: alarm bits raised this sample
    drive: int = 1  # how the cascade was driven last sample (-1: not yet, see SAFE_DRIVE)


GLUE, N_GLUE = packed(GlueState)
SAFE_DRIVE = 10
"""``drive`` in a safe state is ``SAFE_DRIVE + mode``; in normal operation it is the
procedure's POSITION_CONTROL or COMPENSATION."""


def check_procedure_config(config: Config) -> None:
    """Reject a config whose procedure does not fit inside its safety limits.

    Raises
    ------
    UserError
        One line naming the key, its value and what it must be below.
    """
    procedure, supervisor = config.procedure, config.supervisor
    desired = config.force_controller.desired_force_n
    insertion = (
        desired + config.membrane.nominal_dc_stiffness_n_per_mm * procedure.insertion_depth_mm
    )
    levels = [
        ("supervisor.contact_min_n", supervisor.contact_min_n),
        ("procedure.touch_threshold_n", procedure.touch_threshold_n),
        ("force_controller.desired_force_n", desired),
        ("the insertion force desired_force_n + P_fn(0) * procedure.insertion_depth_mm", insertion),
        ("procedure.contact_force_max_n", procedure.contact_force_max_n),
        ("supervisor.force_trip_n", supervisor.force_trip_n),
        ("supervisor.force_limit_n", supervisor.force_limit_n),
    ]
    for (low_name, low), (high_name, high) in itertools.pairwise(levels):
        if not low < high:
            raise UserError(
                f"config: {low_name} = {low:.4g} N must be below {high_name} = {high:.4g} N "
                "(contact < touch < desired < insertion < success band < trip < limit)"
            )
    if procedure.contact_force_min_n >= desired:
        raise UserError(
            f"config: procedure.contact_force_min_n = {procedure.contact_force_min_n} N must be "
            f"below force_controller.desired_force_n = {desired} N"
        )
    top_speed = config.stage.top_speed_mm_s
    speeds = {
        "procedure.approach_speed_mm_s": procedure.approach_speed_mm_s,
        "procedure.insertion_speed_mm_s": procedure.insertion_speed_mm_s,
        "procedure.withdraw_speed_mm_s": procedure.withdraw_speed_mm_s,
        "supervisor.retract_speed_mm_s": supervisor.retract_speed_mm_s,
    }
    for name, speed in speeds.items():
        if speed >= top_speed:
            raise UserError(
                f"config: {name} = {speed} mm/s must be below the stage's top speed "
                f"{top_speed:.4g} mm/s (stage.command_limit_v * gain / pole)"
            )
    if procedure.encoder_test_tolerance_mm >= procedure.encoder_test_mm:
        raise UserError(
            f"config: procedure.encoder_test_tolerance_mm = {procedure.encoder_test_tolerance_mm}"
            f" mm must be below procedure.encoder_test_mm = {procedure.encoder_test_mm} mm"
        )


@dataclass
class ControllerArrays:
    """The device controller's parameter and state vectors, block by block."""

    cascade_p: NDArray[np.float64]
    cascade_s: NDArray[np.float64]
    supervisor_p: NDArray[np.float64]
    supervisor_s: NDArray[np.float64]
    procedure_p: NDArray[np.float64]
    procedure_s: NDArray[np.float64]
    glue: NDArray[np.float64]

    @classmethod
    def build(
        cls,
        config: Config,
        mode: Mode,
        position: float,
        auto_start: bool = True,
        hold_force: bool = False,
    ) -> ControllerArrays:
        """The controller at rest at ``position`` (mm), out of contact, before the start.

        With ``hold_force`` the procedure stops at SETTLE and holds the contact force.

        Raises
        ------
        UserError
            When the procedure does not fit the safety limits (:func:`check_procedure_config`)
            or ``mode`` is ``none``, which cannot hold a contact force.
        """
        if mode == Mode.NONE:
            raise UserError(
                "--mode none: the procedure needs a compensation mode (force or force+dob)"
            )
        check_procedure_config(config)
        controller = Cascade.from_config(config, mode)
        supervisor = Supervisor.from_config(config)
        procedure = Procedure(config, int(mode), auto_start, hold_force)
        glue = np.zeros(N_GLUE)
        glue[GLUE.enable] = 1.0
        glue[GLUE.cutter_target] = config.cutter.in_tube_mm
        glue[GLUE.drive] = -1.0
        return cls(
            cascade_p=controller.params(),
            cascade_s=controller.initial_state(Mode.NONE, position, 0.0),
            supervisor_p=supervisor.params(),
            supervisor_s=supervisor.initial_state(),
            procedure_p=procedure.params(),
            procedure_s=procedure.initial_state(position),
            glue=glue,
        )

    def copy(self) -> ControllerArrays:
        """Independent copies of every vector."""
        return ControllerArrays(*(np.array(v, copy=True) for v in self.__dict__.values()))

    def sample(
        self,
        position: float,
        force: float,
        position_valid: bool = True,
        force_valid: bool = True,
        period: float | None = None,
        cutter: float = 0.0,
        request: int = 0,
    ) -> float:
        """One device sample (:func:`controller_sample`) on these vectors: the command in V.

        ``period`` defaults to the configured control period.
        """
        if period is None:
            period = float(self.supervisor_p[sup.PARAMS.period])
        return float(
            controller_sample(
                self.cascade_p,
                self.cascade_s,
                self.supervisor_p,
                self.supervisor_s,
                self.procedure_p,
                self.procedure_s,
                self.glue,
                position,
                force,
                position_valid,
                force_valid,
                period,
                cutter,
                request,
            )
        )


@njit(cache=True, inline="always", error_model="numpy")
def controller_sample(
    cp: NDArray[np.float64],
    cs: NDArray[np.float64],
    sp: NDArray[np.float64],
    ss: NDArray[np.float64],
    pp: NDArray[np.float64],
    ps: NDArray[np.float64],
    glue: NDArray[np.float64],
    position: float,
    force: float,
    position_valid: bool,
    force_valid: bool,
    period: float,
    cutter: float,
    request: int,
) -> float:
    """One device sample from the readings: returns the stage command in V.

    Parameters
    ----------
    cp, cs, sp, ss, pp, ps, glue
        The blocks' vectors (:class:`ControllerArrays`), updated in place.
    position, force
        Encoder (mm) and force-sensor (N) readings, as they arrived (any value).
    position_valid, force_valid
        Whether each reading arrived this sample.
    period
        Time since the previous sample, s (device clock).
    cutter
        The CR mechanism's reported position, mm.
    request
        An operator request: ``REQUEST_NONE``, ``_HOLD``, ``_RETRACT``, ``_REARM`` or ``_START``.

    The cutter target, drive enable, acceptance and alarms of the sample are left in ``glue``.
    """
    S = sup.STATE
    P = steps.STATE
    # 1. screening
    alarms = sup.screen_timing(sp, ss, period)
    position_alarms = sup.screen_position(sp, ss, position, position_valid, period)
    force_alarms = sup.screen_force(sp, ss, force, force_valid)
    alarms |= position_alarms | force_alarms
    position_ok = position_alarms == 0
    force_ok = force_alarms == 0
    accepted = position_ok and force_ok and not alarms & sup.ALARM.overrun
    step_before = int(ps[P.step])
    compensating = ss[S.mode] == sup.ARMED and ps[P.control] == steps.COMPENSATION
    if force_ok:
        alarms |= sup.watch_loop(sp, ss, ps[P.setpoint], compensating)

    # 2. operator requests
    if request == sup.REQUEST_HOLD or request == sup.REQUEST_RETRACT:
        alarms |= sup.ALARM.operator
    elif request == sup.REQUEST_REARM:
        if sup.rearm(ss, alarms):
            if step_before == steps.FAILED or step_before == steps.DONE:
                steps.go(ps, steps.IDLE)
            ps[P.control] = steps.POSITION_CONTROL
            ps[P.reference] = ss[S.position]
    elif request == sup.REQUEST_START and step_before == steps.IDLE:
        ps[P.start_requested] = 1.0

    # 3. the procedure, while armed, on accepted samples
    estimate = cs[cascade.STATE.disturbance_estimate]
    tared = ss[S.force]
    if ss[S.mode] == sup.ARMED and accepted and not alarms & sup.TRIPS:
        pause_alarm = alarms & (sup.ALARM.contact_lost | sup.ALARM.motion_excess) != 0
        steps.procedure_step(pp, ps, ss[S.position], tared, estimate, cutter, pause_alarm)
        if ps[P.self_test_done] != 0.0:
            sup.apply_self_test(ss, ps[P.force_zero], ps[P.noise])
        if ps[P.step] == steps.FAILED and step_before != steps.FAILED:
            alarms |= sup.ALARM.procedure_fault

    # 4. trips: the rule chooses the safe state; a safe state only escalates
    ss[S.latched] = int(ss[S.latched]) | alarms
    known = sup.force_known(ss)
    in_contact = steps.in_contact_step(step_before) or (
        known and ss[S.force] > sp[sup.PARAMS.contact_min]
    )
    if alarms & sup.TRIPS:
        if request == sup.REQUEST_HOLD:
            sup.enter_safe_state(ss, sup.HOLD, alarms & sup.TRIPS)
        elif request == sup.REQUEST_RETRACT:
            sup.enter_safe_state(ss, sup.RETRACT, alarms & sup.TRIPS)
        sup.enter_safe_state(
            ss, sup.safe_state_for(int(ss[S.latched]), in_contact), alarms & sup.TRIPS
        )
    mode = int(ss[S.mode])
    if mode != sup.ARMED and ps[P.step] != steps.FAILED and ps[P.step] != steps.DONE:
        steps.fail(ps, steps.REASON_SAFETY)
    if mode == sup.RETRACT and sup.retract_timed_out(sp, ss, in_contact):
        alarms |= sup.ALARM.retract_timeout
        ss[S.latched] = int(ss[S.latched]) | alarms
        sup.enter_safe_state(ss, sup.DISABLE, sup.ALARM.retract_timeout)
        mode = sup.DISABLE

    # 5. the command: decide how the cascade is driven, then step it once
    command = ss[S.command]
    drive = int(glue[GLUE.drive])
    rebase = ss[S.rebase] != 0.0
    run = False
    new_drive = drive
    cascade_mode = 0
    reference = 0.0
    if mode == sup.ARMED:
        glue[GLUE.cutter_target] = ps[P.cutter_target]
        if accepted:
            run = True
            new_drive = int(ps[P.control])
            if new_drive == steps.COMPENSATION:
                cascade_mode = int(pp[steps.PARAMS.mode])
                cs[cascade.STATE.force_setpoint] = ps[P.setpoint]
                cs[cascade.STATE.reference_offset] = ps[P.offset]
                if drive != steps.COMPENSATION:
                    cascade.engage_force_control(cp, cs, tared, cascade_mode)
            else:
                reference = ps[P.reference]
    else:
        # the cutter goes back inside the tube, or stays home once the tube is released
        released = ps[P.released] != 0.0
        glue[GLUE.cutter_target] = (
            pp[steps.PARAMS.cutter_home] if released else pp[steps.PARAMS.cutter_in_tube]
        )
        if mode == sup.DISABLE:
            command = 0.0
        elif position_ok:
            run = True
            new_drive = SAFE_DRIVE + mode
            if mode == sup.HOLD:
                reference = ss[S.hold_reference]
            else:
                reference = sup.retract_reference(sp, ss, estimate, known and in_contact)
    if run:
        if cascade_mode == 0:
            if drive != new_drive or rebase:  # a new drive, or the encoder jumped: no bump
                cascade.engage_position_control(cp, cs, reference, ss[S.position], rebase)
                ss[S.rebase] = 0.0
            cs[cascade.STATE.hold_position] = reference
        command = cascade.cascade_step(cp, cs, ss[S.position], tared, cascade_mode)
        drive = new_drive

    # 6. the guard
    if mode != sup.DISABLE:
        guard = sup.guard_command(sp, ss, command)
        if guard:
            alarms |= guard
            ss[S.latched] = int(ss[S.latched]) | guard
            sup.enter_safe_state(ss, sup.safe_state_for(int(ss[S.latched]), in_contact), guard)
            if ss[S.mode] == sup.DISABLE:
                command = 0.0
    else:
        ss[S.command] = 0.0
    ss[S.alarms] = alarms
    glue[GLUE.command] = command
    glue[GLUE.enable] = 0.0 if ss[S.mode] == sup.DISABLE else 1.0
    glue[GLUE.accepted] = 1.0 if accepted else 0.0
    glue[GLUE.alarms] = alarms
    glue[GLUE.drive] = drive
    return command
