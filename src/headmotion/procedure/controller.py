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

The blocks are nested in one parameter and one state vector (:class:`ControllerParams`,
:class:`ControllerState`), each reached by its base offset, and the sample's inputs and
outputs are the first fields of the state; so this function allocates nothing and never
raises, whatever the readings.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import cascade
from headmotion.control.cascade import Cascade, Mode
from headmotion.errors import UserError
from headmotion.layout import packed, span
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.steps import Procedure
from headmotion.procedure.supervisor import Supervisor


class ControllerParams(NamedTuple):
    """Parameter layout of the device controller: its blocks, nested (see
    :mod:`headmotion.layout`)."""

    cascade: int = cascade.N_PARAMS
    supervisor: int = sup.N_PARAMS
    procedure: int = steps.N_PARAMS


class ControllerState(NamedTuple):
    """State layout of the device controller: field sizes. The sample's inputs come first
    (the caller writes them before :func:`controller_sample`), then its outputs, then the
    blocks' own states."""

    position: int = 1  # in: encoder reading, mm (any value)
    force: int = 1  # in: force-sensor reading, N (any value)
    position_valid: int = 1  # in: 1 when the encoder reading arrived this sample
    force_valid: int = 1  # in: 1 when the force reading arrived this sample
    period: int = 1  # in: time since the previous sample, s (device clock)
    cutter: int = 1  # in: the CR mechanism's reported position, mm
    request: int = 1  # in: an operator request (supervisor.REQUEST_NONE, ...)
    command: int = 1  # out: stage command, V
    cutter_target: int = 1  # out: CR mechanism target, mm
    enable: int = 1  # out: 1 while the stage drive is enabled
    accepted: int = 1  # out: 1 when this sample reached the controller
    alarms: int = 1  # out: alarm bits raised this sample
    drive: int = 1  # how the cascade was driven last sample (-1: not yet, see SAFE_DRIVE)
    cascade: int = cascade.N_STATE
    supervisor: int = sup.N_STATE
    procedure: int = steps.N_STATE


PARAMS, N_PARAMS = packed(ControllerParams)
STATE, N_STATE = packed(ControllerState)
RECOVERABLE_TRIPS = sup.ALARM.force_trip | sup.ALARM.procedure_fault
"""The only trips a re-touch may follow: the force heading for the trip level, and the
procedure's own abort; any alarm of the sensors, the encoder, the timing or the drive rules
it out."""
SAFE_DRIVE = 10
"""``drive`` in a safe state is ``SAFE_DRIVE + mode``; in normal operation it is the
procedure's POSITION_CONTROL or COMPENSATION."""


def check_procedure_config(config: Config) -> None:
    """Reject a config whose procedure does not fit inside its safety limits.

    Parameters
    ----------
    config
        The configuration.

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
    """The device controller's parameter and state vectors (:class:`ControllerParams`,
    :class:`ControllerState`), with views of each block's part for Python-side readers."""

    params: NDArray[np.float64]
    state: NDArray[np.float64]
    cascade_p: NDArray[np.float64] = field(init=False, repr=False)
    cascade_s: NDArray[np.float64] = field(init=False, repr=False)
    supervisor_p: NDArray[np.float64] = field(init=False, repr=False)
    supervisor_s: NDArray[np.float64] = field(init=False, repr=False)
    procedure_p: NDArray[np.float64] = field(init=False, repr=False)
    procedure_s: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for block in ("cascade", "supervisor", "procedure"):
            setattr(self, f"{block}_p", self.params[span(ControllerParams, block)])
            setattr(self, f"{block}_s", self.state[span(ControllerState, block)])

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

        Parameters
        ----------
        config
            The configuration.
        mode
            The compensation mode engaged from the touch on.
        position
            The encoder reading at rest, mm.
        auto_start
            Start the procedure at once (else on a start request).
        hold_force
            Stop the procedure at SETTLE and hold the contact force.

        Returns
        -------
        ControllerArrays
            The vectors.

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
        params = np.zeros(N_PARAMS)
        params[span(ControllerParams, "cascade")] = controller.params()
        params[span(ControllerParams, "supervisor")] = supervisor.params()
        params[span(ControllerParams, "procedure")] = procedure.params()
        state = np.zeros(N_STATE)
        state[STATE.enable] = 1.0
        state[STATE.cutter_target] = config.cutter.in_tube_mm
        state[STATE.drive] = -1.0
        state[span(ControllerState, "cascade")] = controller.initial_state(Mode.NONE, position, 0.0)
        state[span(ControllerState, "supervisor")] = supervisor.initial_state()
        state[span(ControllerState, "procedure")] = procedure.initial_state(position)
        return cls(params, state)

    def copy(self) -> ControllerArrays:
        """Independent copies of both vectors.

        Returns
        -------
        ControllerArrays
            The copy.
        """
        return ControllerArrays(self.params.copy(), self.state.copy())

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
        """One device sample (:func:`controller_sample`) on these vectors.

        Parameters
        ----------
        position, force
            Encoder (mm) and force-sensor (N) readings, as they arrived (any value).
        position_valid, force_valid
            Whether each reading arrived this sample.
        period
            Time since the previous sample, s; defaults to the configured control period.
        cutter
            The CR mechanism's reported position, mm.
        request
            An operator request (``supervisor.REQUEST_NONE``, ...).

        Returns
        -------
        float
            The stage command, V.
        """
        if period is None:
            period = float(self.supervisor_p[sup.PARAMS.period])
        write_sample(
            self.state, position, force, position_valid, force_valid, period, cutter, request
        )
        return float(controller_sample(self.params, self.state))


@njit(cache=True, inline="always", error_model="numpy")
def write_sample(
    s: NDArray[np.float64],
    position: float,
    force: float,
    position_valid: bool,
    force_valid: bool,
    period: float,
    cutter: float,
    request: int,
) -> None:
    """Write one sample's inputs into the controller's state, for :func:`controller_sample`.

    Parameters
    ----------
    s
        The controller's state (:class:`ControllerState`).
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
    """
    s[STATE.position] = position
    s[STATE.force] = force
    s[STATE.position_valid] = 1.0 if position_valid else 0.0
    s[STATE.force_valid] = 1.0 if force_valid else 0.0
    s[STATE.period] = period
    s[STATE.cutter] = cutter
    s[STATE.request] = request


@njit(cache=True, inline="always", error_model="numpy")
def write_second_force(s: NDArray[np.float64], reading: float, valid: bool) -> None:
    """Write the second, diverse force channel's reading for :func:`controller_sample`.

    Only a device with ``safety.second_sensor`` has one; the supervisor ignores it otherwise.

    Parameters
    ----------
    s
        The controller's state (:class:`ControllerState`).
    reading
        The second channel's reading, N (any value).
    valid
        Whether it arrived this sample.
    """
    s[STATE.supervisor + sup.STATE.second_force] = reading
    s[STATE.supervisor + sup.STATE.second_valid] = 1.0 if valid else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def controller_sample(p: NDArray[np.float64], s: NDArray[np.float64]) -> float:
    """One device sample from the readings in ``s`` (:func:`write_sample`): the stage command.

    Parameters
    ----------
    p, s
        The controller's vectors (:class:`ControllerParams`, :class:`ControllerState`); the
        blocks' states are updated in place, and the sample's outputs (command, cutter
        target, drive enable, acceptance and alarms) are left in ``s``.

    Returns
    -------
    float
        The stage command, V.
    """
    S = sup.STATE
    P = steps.STATE
    CP, CS = PARAMS.cascade, STATE.cascade
    SP, SS = PARAMS.supervisor, STATE.supervisor
    PP, PS = PARAMS.procedure, STATE.procedure
    position = s[STATE.position]
    force = s[STATE.force]
    position_valid = s[STATE.position_valid] != 0.0
    force_valid = s[STATE.force_valid] != 0.0
    period = s[STATE.period]
    cutter = s[STATE.cutter]
    request = int(s[STATE.request])
    # 1. screening
    alarms = sup.screen_timing(p, s, period, SP, SS)
    position_alarms = sup.screen_position(p, s, position, position_valid, period, SP, SS)
    force_alarms = sup.screen_force(p, s, force, force_valid, SP, SS)
    if force_alarms == 0:
        force_alarms = sup.screen_second_force(p, s, SP, SS)
    alarms |= position_alarms | force_alarms
    position_ok = position_alarms == 0
    force_ok = (force_alarms & ~sup.ALARM.force_suspect) == 0
    accepted = position_ok and force_ok and not alarms & sup.ALARM.overrun
    step_before = int(s[PS + P.step])
    compensating = s[SS + S.mode] == sup.ARMED and s[PS + P.control] == steps.COMPENSATION
    if force_ok:
        alarms |= sup.watch_loop(p, s, s[PS + P.setpoint], compensating, SP, SS)

    # 2. operator requests
    if request == sup.REQUEST_HOLD or request == sup.REQUEST_RETRACT:
        alarms |= sup.ALARM.operator
    elif request == sup.REQUEST_REARM:
        if sup.rearm(s, alarms, SS):
            if step_before == steps.FAILED or step_before == steps.DONE:
                steps.go(s, steps.IDLE, PS)
                s[PS + P.restart] = 0.0  # an operator's re-arm starts a new procedure
            s[PS + P.control] = steps.POSITION_CONTROL
            s[PS + P.reference] = s[SS + S.position]
    elif request == sup.REQUEST_START and step_before == steps.IDLE:
        s[PS + P.start_requested] = 1.0

    # 3. the procedure, while armed, on accepted samples
    estimate = s[CS + cascade.STATE.disturbance_estimate]
    tared = s[SS + S.force]
    if s[SS + S.mode] == sup.ARMED and accepted and not alarms & sup.TRIPS:
        pause_alarm = alarms & (sup.ALARM.contact_lost | sup.ALARM.motion_excess) != 0
        s[PS + P.position] = s[SS + S.position]
        s[PS + P.force] = tared
        s[PS + P.cutter] = cutter
        s[PS + P.pause] = 1.0 if pause_alarm else 0.0
        steps.procedure_step(p, s, PP, PS)
        if s[PS + P.self_test_done] != 0.0:
            sup.apply_self_test(s, s[PS + P.force_zero], s[PS + P.noise], SS)
        if s[PS + P.step] == steps.FAILED and step_before != steps.FAILED:
            alarms |= sup.ALARM.procedure_fault

    # the travel bounds, while armed: the approach from its start, contact from the touch
    travel_phase = 0
    if s[SS + S.mode] == sup.ARMED:
        if step_before == steps.APPROACH:
            travel_phase = 1
        elif steps.in_contact_step(step_before):
            travel_phase = 2
    alarms |= sup.watch_travel(p, s, travel_phase, SP, SS)

    # 4. trips: the rule chooses the safe state; a safe state only escalates
    s[SS + S.latched] = int(s[SS + S.latched]) | alarms
    known = sup.force_known(s, SS)
    in_contact = steps.in_contact_step(step_before) or (
        known and s[SS + S.force] > p[SP + sup.PARAMS.contact_min]
    )
    if alarms & sup.TRIPS:
        if request == sup.REQUEST_HOLD:
            sup.enter_safe_state(s, sup.HOLD, alarms & sup.TRIPS, SS)
        elif request == sup.REQUEST_RETRACT:
            sup.enter_safe_state(s, sup.RETRACT, alarms & sup.TRIPS, SS)
        sup.enter_safe_state(
            s, sup.safe_state_for(int(s[SS + S.latched]), in_contact), alarms & sup.TRIPS, SS
        )
    mode = int(s[SS + S.mode])
    if mode != sup.ARMED and s[PS + P.step] != steps.FAILED and s[PS + P.step] != steps.DONE:
        steps.fail(s, steps.REASON_SAFETY, PS)
    if mode == sup.RETRACT and sup.retract_timed_out(p, s, in_contact, SP, SS):
        alarms |= sup.ALARM.retract_timeout
        s[SS + S.latched] = int(s[SS + S.latched]) | alarms
        sup.enter_safe_state(s, sup.DISABLE, sup.ALARM.retract_timeout, SS)
        mode = sup.DISABLE
    if mode == sup.RETRACT:
        # recovery before the incision: once the retract is done and the tube off the
        # membrane, wait, re-arm and touch again from initial_gap_mm behind where the contact
        # ended; only after the force trip or the procedure's own abort
        latched = int(s[SS + S.latched])
        recoverable = latched & sup.TRIPS & ~RECOVERABLE_TRIPS == 0
        retracted = s[SS + S.retract_reference] <= s[SS + S.retract_target]
        off_membrane = retracted and known and tared < p[SP + sup.PARAMS.contact_min]
        if steps.recovery_due(p, s, recoverable, off_membrane, PP, PS) and sup.rearm(s, alarms, SS):
            standoff = (
                s[SS + S.retract_target]
                + p[SP + sup.PARAMS.retract_distance]
                - p[PP + steps.PARAMS.withdraw_distance]
            )
            steps.restart(s, s[SS + S.position], standoff, PS)
            mode = sup.ARMED

    # 5. the command: decide how the cascade is driven, then step it once
    command = s[SS + S.command]
    stop_running = False
    drive = int(s[STATE.drive])
    rebase = s[SS + S.rebase] != 0.0
    run = False
    new_drive = drive
    cascade_mode = cascade.POSITION_ONLY
    reference = 0.0
    if mode == sup.ARMED:
        s[STATE.cutter_target] = s[PS + P.cutter_target]
        if accepted:
            run = True
            new_drive = int(s[PS + P.control])
            if new_drive == steps.COMPENSATION:
                cascade_mode = int(p[PP + steps.PARAMS.mode])
                s[CS + cascade.STATE.force_setpoint] = s[PS + P.setpoint]
                s[CS + cascade.STATE.reference_offset] = s[PS + P.offset]
                if drive != steps.COMPENSATION:
                    cascade.engage_force_control(p, s, tared, cascade_mode, CP, CS)
            else:
                reference = s[PS + P.reference]
    else:
        # the cutter goes back inside the tube, or stays home once the tube is released
        released = s[PS + P.released] != 0.0
        s[STATE.cutter_target] = (
            p[PP + steps.PARAMS.cutter_home] if released else p[PP + steps.PARAMS.cutter_in_tube]
        )
        if mode == sup.DISABLE:
            stop_running = sup.stopping(s, SS)  # before this sample's countdown
            command = sup.stop_command(p, s, SP, SS)
        elif position_ok:
            run = True
            new_drive = SAFE_DRIVE + mode
            if mode == sup.HOLD:
                reference = s[SS + S.hold_reference]
            else:
                reference = sup.retract_reference(p, s, estimate, known and in_contact, SP, SS)
    if run:
        if cascade_mode == cascade.POSITION_ONLY:
            if drive != new_drive or rebase:  # a new drive, or the encoder jumped: no bump
                cascade.engage_position_control(s, reference, s[SS + S.position], rebase, CS)
                s[SS + S.rebase] = 0.0
            s[CS + cascade.STATE.hold_position] = reference
        command = cascade.cascade_step(p, s, s[SS + S.position], tared, cascade_mode, CP, CS)
        drive = new_drive

    # 6. the guard
    if mode != sup.DISABLE:
        guard = sup.guard_command(p, s, command, SP, SS)
        if guard:
            alarms |= guard
            s[SS + S.latched] = int(s[SS + S.latched]) | guard
            sup.enter_safe_state(
                s, sup.safe_state_for(int(s[SS + S.latched]), in_contact), guard, SS
            )
            if s[SS + S.mode] == sup.DISABLE:
                command = 0.0
    else:
        s[SS + S.command] = command
    s[SS + S.alarms] = alarms
    s[STATE.command] = command
    powered = s[SS + S.mode] != sup.DISABLE or stop_running or sup.stopping(s, SS)
    s[STATE.enable] = 1.0 if powered else 0.0
    s[STATE.accepted] = 1.0 if accepted else 0.0
    s[STATE.alarms] = alarms
    s[STATE.drive] = drive
    return command
