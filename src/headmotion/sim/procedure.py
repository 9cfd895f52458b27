"""Whole procedures in simulation: the device controller against the plant, with faults.

Per control period ``[t_k, t_k+1)``:

1. the plant senses (:func:`~headmotion.sim.plant.plant_sense`, with the device-side faults):
   the sensors read the stage position and the contact force (noise, quantisation), and the
   injected faults corrupt, drop or freeze the readings (:mod:`headmotion.plant.faults`);
2. unless the controller's sample is late (an overrun fault), the device controller
   (:func:`~headmotion.procedure.controller.controller_sample`: supervisor, procedure,
   cascade) turns them into the stage command and the cutter target; a late sample leaves the
   drive holding the previous command;
3. the plant advances (:func:`~headmotion.sim.plant.plant_advance`: the CR mechanism, stage
   sub-steps with friction, the fused membrane update, the head motion plus any startle; a
   stalled stage stays where it is).

The kernel also keeps the truth the device cannot see: the true force, the relative motion of
the tube against the membrane during (c)-(d), and, per injected fault, the first sample at
which the supervisor raised an alarm that detects it. It stops a short while after the
procedure has finished (:func:`~headmotion.procedure.outcome.finished`). What the outcome is
(state names, events, success and reason, step spans) is decided by
:mod:`headmotion.procedure.outcome`, as for the runtime; the simulator adds only the checks of
the truth. :func:`run_procedure_batch` runs many procedures in parallel; like the simulation
kernel, every scenario's noise is a pure function of its seed, so a batch equals its
scenarios run one by one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.config import Config
from headmotion.control import cascade
from headmotion.control.cascade import Mode
from headmotion.layout import field_names, packed, stack_batch
from headmotion.plant import faults, stage
from headmotion.plant.faults import Fault
from headmotion.plant.head import HeadMotion
from headmotion.plant.noise import stream_key
from headmotion.procedure import outcome, steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import PARAMS as CONTROLLER_PARAMS
from headmotion.procedure.controller import STATE as CONTROLLER
from headmotion.procedure.controller import (
    ControllerArrays,
    controller_sample,
    write_sample,
    write_second_force,
)
from headmotion.procedure.outcome import MAX_EVENTS, N_EVENT, ProcedureEvent, Verdict, step_time
from headmotion.sim import plant
from headmotion.sim.plant import plant_advance, plant_sense


class Record(NamedTuple):
    """One recorded control step: field sizes (all 1); the names are the columns."""

    t_s: int = 1
    x_mm: int = 1
    encoder_mm: int = 1  # the position reading the controller got
    d_mm: int = 1
    force_measured_n: int = 1  # the reading as it arrived (NaN for faults that make it so)
    force_true_n: int = 1
    force_reference_n: int = 1
    d_hat_mm: int = 1
    u_v: int = 1
    cutter_mm: int = 1
    procedure_state: int = 1
    supervisor_state: int = 1
    alarms: int = 1
    accepted: int = 1
    relative_motion_mm: int = 1  # true, during (c)-(d): (x - d) against (c)'s start + advance


class Summary(NamedTuple):
    """The kernel's summary of one procedure: field sizes."""

    steps: int = 1
    max_true_force: int = 1
    engaged_steps: int = 1  # samples in (c)-(d)
    engaged_max_force: int = 1
    engaged_min_force: int = 1
    engaged_max_relative: int = 1
    engaged_force_error_sq: int = 1  # sum of (F_true - F_ref)^2 over (c)-(d), N^2
    engaged_contact_lost: int = 1
    non_finite_commands: int = 1
    out_of_range_commands: int = 1
    max_command: int = 1
    events: int = 1  # rows written, and beyond the log's length, rows lost
    first_engaged_step: int = 1


class DetectionRow(NamedTuple):
    """Per injected fault: field sizes."""

    observable: int = 1  # first step at which the device could see the fault
    detected: int = 1  # first step with an alarm that detects it


RECORD, N_RECORD = packed(Record)
DETECTION, N_DETECTION = packed(DetectionRow)
RECORD_COLUMNS = field_names(Record)
SUMMARY, N_SUMMARY = packed(Summary)
NOT_DETECTED = -1.0
NEVER = -2.0
"""``observable`` of a fault that can no longer show."""

# where the blocks lie in the device controller's state
CASCADE = CONTROLLER.cascade
SUPERVISOR = CONTROLLER.supervisor
PROCEDURE = CONTROLLER.procedure


class ProcedureArrays(NamedTuple):
    """The procedure kernel's bundle for one procedure (or, stacked by
    :func:`~headmotion.layout.stack_batch`, for a batch): the device controller's and the
    plant's vectors, the head motion's samples, the alarms that detect each injected fault,
    and the noise seed."""

    controller_p: NDArray[np.float64]
    controller_s: NDArray[np.float64]
    plant_p: NDArray[np.float64]
    plant_s: NDArray[np.float64]
    head_samples: NDArray[np.float64]
    detect_masks: NDArray[np.float64]
    seed: int


class ProcedureOutputs(NamedTuple):
    """What the procedure kernel writes for one procedure (or a stacked batch)."""

    summary: NDArray[np.float64]  # Summary
    detections: NDArray[np.float64]  # one DetectionRow per fault slot
    events: NDArray[np.float64]  # rows of outcome.EventRow
    record: NDArray[np.float64]  # rows of Record, possibly none


def procedure_outputs(
    max_steps: int, record_every: int = 1, record: bool = False
) -> ProcedureOutputs:
    """Zeroed outputs for one procedure.

    Parameters
    ----------
    max_steps
        The longest run, control steps.
    record_every
        The recording's decimation.
    record
        Whether to keep the time series.

    Returns
    -------
    ProcedureOutputs
        The arrays.
    """
    rows = (max_steps + record_every - 1) // record_every if record else 0
    return ProcedureOutputs(
        summary=np.zeros(N_SUMMARY),
        detections=np.zeros((faults.MAX_FAULTS, N_DETECTION)),
        events=np.zeros((MAX_EVENTS, N_EVENT)),
        record=np.zeros((rows, N_RECORD)),
    )


@compiled_loop
def run_procedure(
    arrays: ProcedureArrays,
    max_steps: int,
    settle_steps: int,
    out: ProcedureOutputs,
    record_every: int,
    min_steps: int = 0,
) -> None:
    """Run one procedure, in place, until it has ended and settled (and run ``min_steps``) or
    ``max_steps``.

    Parameters
    ----------
    arrays
        The bundle; the controller and plant states hold the initial state and are left at
        the final one.
    max_steps
        The longest run, control steps.
    settle_steps
        How long the run goes on once the procedure has finished (:func:`outcome.finished`).
    out
        ``summary`` receives the truth; ``detections`` (one row per fault slot) the first
        step the device could see the fault and the first step an alarm of the slot's
        ``detect_masks`` bits was raised at or after its start (``NOT_DETECTED`` if never);
        ``events`` the state changes and new alarms; ``record`` every ``record_every``-th
        step.
    record_every
        The recording's decimation.
    min_steps
        The least run, control steps, however early the procedure has settled (a fault
        campaign observes each run well after its fault).
    """
    cp = arrays.controller_p
    cs = arrays.controller_s
    plant_p = arrays.plant_p
    plant_s = arrays.plant_s
    head_samples = arrays.head_samples
    detect_masks = arrays.detect_masks
    summary = out.summary
    detections = out.detections
    events = out.events
    record = out.record
    key = stream_key(arrays.seed)
    ts = plant_p[plant.PARAMS.control_period]
    n_record = record.shape[0]
    faults_at = plant.PARAMS.faults  # where the fault list lies in the plant's parameters
    n_faults = faults.fault_count(plant_p, faults_at)
    for i in range(detections.shape[0]):
        detections[i, DETECTION.observable] = NOT_DETECTED
        detections[i, DETECTION.detected] = NOT_DETECTED
    supervisor_at = CONTROLLER_PARAMS.supervisor
    stall_voltage = cp[supervisor_at + sup.PARAMS.stall_voltage]
    stall_window = int(cp[supervisor_at + sup.PARAMS.stall_samples])
    driven = np.zeros(detections.shape[0], dtype=np.int64)  # stalled and driven, in a row

    command = 0.0
    skip_until = 0
    last_sample = -1
    max_true = 0.0
    engaged = 0
    engaged_max = 0.0
    engaged_min = math.inf
    engaged_relative = 0.0
    engaged_error_sq = 0.0
    engaged_indentation = 0.0
    engaged_lost = 0
    first_engaged = -1
    non_finite = 0
    out_of_range = 0
    max_command = 0.0
    limit = plant_p[plant.PARAMS.stage + stage.PARAMS.command_limit]
    n_events = 0
    previous_step = -1
    previous_mode = -1
    previous_alarms = 0
    settled = 0
    k = 0
    for k in range(max_steps):
        t = k * ts
        head, true_force, reading, force_valid, measured_position = plant_sense(
            plant_p, plant_s, head_samples, key, k, True
        )
        position = plant_s[plant.POSITION]
        max_true = max(max_true, true_force)

        late = faults.late_steps(plant_p, k, ts, faults_at)
        if late > 0 and k >= skip_until:
            skip_until = k + late
        sampled = k >= skip_until
        # before this sample: a step shows only against readings before it
        history = cs[SUPERVISOR + sup.STATE.history]
        position_seen = cs[SUPERVISOR + sup.STATE.position_seen] != 0.0
        force_trusted = sup.force_known(cs, SUPERVISOR)
        if sampled:
            period = (k - last_sample) * ts  # the device's clock: one period before step 0
            last_sample = k
            cutter_position = plant_s[plant.CUTTER]
            write_sample(
                cs,
                measured_position,
                reading,
                plant_s[plant.STATE.encoder_valid] != 0.0,
                force_valid,
                period,
                cutter_position,
                sup.REQUEST_NONE,
            )
            second = plant_s[plant.STATE.second_reading]
            write_second_force(cs, second, math.isfinite(second))
            command = controller_sample(cp, cs)
            alarms = int(cs[SUPERVISOR + sup.STATE.alarms])
        else:
            alarms = 0
        if not math.isfinite(command):
            non_finite += 1
        elif abs(command) > limit:
            out_of_range += 1
        max_command = max(max_command, abs(command))
        applied = command if cs[CONTROLLER.enable] != 0.0 else 0.0

        step_now = int(cs[PROCEDURE + steps.STATE.step])
        mode_now = int(cs[SUPERVISOR + sup.STATE.mode])
        stalled = faults.stage_stalled(plant_p, k, faults_at)
        for i in range(n_faults):
            slot = faults.slot_at(i, faults_at)
            start = plant_p[slot + faults.SLOT.start]
            if k < start:
                continue
            if detections[i, DETECTION.observable] == NOT_DETECTED:
                kind = int(plant_p[slot + faults.SLOT.kind])
                seen = True
                seen_at = k
                if faults.force_sensor_kind(kind) and not force_trusted:
                    # the supervisor already distrusts the force (an earlier fault): a reading
                    # that goes wrong now changes nothing it does, and has nothing to show
                    detections[i, DETECTION.observable] = NEVER
                    seen = False
                elif kind == faults.STALL:
                    # a stalled stage shows only once driven beyond breakaway as long as the
                    # stall detector needs: shorter, it looks like stiction
                    drive = abs(cs[SUPERVISOR + sup.STATE.command])  # as guarded: before a trip
                    driven[i] = driven[i] + 1 if stalled and drive > stall_voltage else 0
                    seen = driven[i] >= stall_window
                    seen_at = k - stall_window + 1
                elif kind == faults.OVERRUN:  # a late sample shows when it comes
                    seen = sampled and k > start
                elif (
                    kind == faults.SPIKE or kind == faults.FORCE_BIAS or kind == faults.ENCODER_JUMP
                ):
                    # a reading that steps shows against the readings before it, at the first
                    # sample after the step; with none before, the offset is there from the
                    # start and never shows as a step
                    before = position_seen if kind == faults.ENCODER_JUMP else history >= 2.0
                    seen = sampled and before
                    if sampled and not before:
                        detections[i, DETECTION.observable] = NEVER
                if seen:
                    detections[i, DETECTION.observable] = seen_at
            if detections[i, DETECTION.detected] == NOT_DETECTED:
                seen_by_supervisor = alarms & int(detect_masks[i]) != 0
                # a startle is also what the procedure's own check on the tube's motion on
                # the membrane exists for (issue 17): ending the step is detecting it
                ended = step_now == steps.FAILED and previous_step != steps.FAILED
                kind = int(plant_p[slot + faults.SLOT.kind])
                if seen_by_supervisor or (ended and kind == faults.STARTLE):
                    detections[i, DETECTION.detected] = k
        changed, new_alarms = outcome.event(
            previous_step, previous_mode, previous_alarms, step_now, mode_now, alarms
        )
        if changed:
            n_events = outcome.log_event(events, n_events, k, step_now, mode_now, new_alarms)
        previous_step, previous_mode, previous_alarms = step_now, mode_now, alarms

        relative = 0.0
        if steps.engaged_step(step_now) and mode_now == sup.ARMED:
            if first_engaged < 0:
                first_engaged = k
            if engaged == 0:
                engaged_indentation = position - head
            engaged += 1
            offset = cs[PROCEDURE + steps.STATE.offset]
            relative = (position - head) - engaged_indentation - offset
            engaged_relative = max(engaged_relative, abs(relative))
            engaged_max = max(engaged_max, true_force)
            engaged_min = min(engaged_min, true_force)
            engaged_error_sq += (true_force - cs[PROCEDURE + steps.STATE.setpoint]) ** 2
            if true_force <= 0.0:
                engaged_lost += 1

        if n_record > 0 and k % record_every == 0:
            row = k // record_every
            if row < n_record:
                record[row, RECORD.t_s] = t
                record[row, RECORD.x_mm] = position
                record[row, RECORD.encoder_mm] = measured_position
                record[row, RECORD.d_mm] = head
                record[row, RECORD.force_measured_n] = reading if force_valid else math.nan
                record[row, RECORD.force_true_n] = true_force
                record[row, RECORD.force_reference_n] = cs[PROCEDURE + steps.STATE.setpoint]
                record[row, RECORD.d_hat_mm] = cs[CASCADE + cascade.STATE.disturbance_estimate]
                record[row, RECORD.u_v] = applied
                record[row, RECORD.cutter_mm] = plant_s[plant.CUTTER]
                record[row, RECORD.procedure_state] = step_now
                record[row, RECORD.supervisor_state] = mode_now
                record[row, RECORD.alarms] = alarms
                record[row, RECORD.accepted] = cs[CONTROLLER.accepted]
                record[row, RECORD.relative_motion_mm] = relative

        if outcome.finished(cs):
            settled += 1
            if settled > settle_steps and k >= min_steps:
                break
        else:
            settled = 0

        plant_advance(
            plant_p, plant_s, head_samples, applied, cs[CONTROLLER.cutter_target], k, True
        )

    summary[SUMMARY.steps] = k + 1
    summary[SUMMARY.max_true_force] = max_true
    summary[SUMMARY.engaged_steps] = engaged
    summary[SUMMARY.engaged_max_force] = engaged_max
    summary[SUMMARY.engaged_min_force] = engaged_min if engaged > 0 else 0.0
    summary[SUMMARY.engaged_max_relative] = engaged_relative
    summary[SUMMARY.engaged_force_error_sq] = engaged_error_sq
    summary[SUMMARY.engaged_contact_lost] = engaged_lost
    summary[SUMMARY.non_finite_commands] = non_finite
    summary[SUMMARY.out_of_range_commands] = out_of_range
    summary[SUMMARY.max_command] = max_command
    summary[SUMMARY.events] = n_events
    summary[SUMMARY.first_engaged_step] = first_engaged


@njit(cache=True, parallel=True)
def run_procedure_batch(
    batch: ProcedureArrays,
    max_steps: int,
    settle_steps: int,
    out: ProcedureOutputs,
    min_steps: int = 0,
) -> None:
    """Run many procedures in parallel, without time series.

    Parameters
    ----------
    batch
        The procedures' bundles stacked (:func:`~headmotion.layout.stack_batch`).
    max_steps, settle_steps, min_steps
        As for :func:`run_procedure`, the same for every procedure.
    out
        The outputs stacked: one summary row, one detection table and one event log per
        procedure (``record`` with no rows).
    """
    for i in prange(batch.controller_p.shape[0]):
        arrays = ProcedureArrays(
            batch.controller_p[i],
            batch.controller_s[i],
            batch.plant_p[i],
            batch.plant_s[i],
            batch.head_samples[i],
            batch.detect_masks[i],
            batch.seed[i],  # type: ignore[index]  # stacked: one int per scenario
        )
        outputs = ProcedureOutputs(out.summary[i], out.detections[i], out.events[i], out.record[i])
        run_procedure(arrays, max_steps, settle_steps, outputs, 1, min_steps)


@dataclass
class ProcedureScenario:
    """One procedure: the kernel's bundle, and the faults injected into it."""

    arrays: ProcedureArrays
    faults: tuple[Fault, ...]

    @classmethod
    def build(
        cls,
        config: Config,
        mode: Mode,
        head_motion: HeadMotion,
        fault_list: list[Fault] | tuple[Fault, ...] = (),
        seed: int | None = None,
    ) -> ProcedureScenario:
        """A procedure starting at rest ``procedure.initial_gap_mm`` short of the membrane,
        the cutter in the tube.

        Parameters
        ----------
        config
            The configuration.
        mode
            The compensation mode engaged from the touch on.
        head_motion
            The membrane motion d(t).
        fault_list
            Device-side faults to inject.
        seed
            Noise seed; defaults to ``config.simulation.seed``.

        Returns
        -------
        ProcedureScenario
            The procedure.

        Raises
        ------
        UserError
            When the procedure does not fit the config's safety limits, or ``mode`` is none.
        """
        head0 = float(head_motion.position(np.zeros(1))[0])
        rig = plant.build_plant(
            config, head_motion, head0 - config.procedure.initial_gap_mm, 0.0, fault_list
        )
        position = plant.encoder_reading(rig.params, rig.state)
        controller = ControllerArrays.build(config, mode, position)
        masks = np.zeros(faults.MAX_FAULTS)
        for i, fault in enumerate(fault_list):
            masks[i] = sup.DETECTED_BY[fault.kind]
        arrays = ProcedureArrays(
            controller_p=controller.params,
            controller_s=controller.state,
            plant_p=rig.params,
            plant_s=rig.state,
            head_samples=rig.head_samples,
            detect_masks=masks,
            seed=config.simulation.seed if seed is None else seed,
        )
        return cls(arrays, tuple(fault_list))

    def with_seed(self, seed: int) -> ProcedureScenario:
        """A fresh copy of this procedure (its states copied) with another noise seed.

        Parameters
        ----------
        seed
            The noise seed.

        Returns
        -------
        ProcedureScenario
            The copy.
        """
        a = self.arrays
        arrays = a._replace(controller_s=a.controller_s.copy(), plant_s=a.plant_s.copy(), seed=seed)
        return ProcedureScenario(arrays, self.faults)

    def run(
        self, max_steps: int, settle_steps: int, out: ProcedureOutputs, record_every: int = 1
    ) -> None:
        """Run :func:`run_procedure` on this procedure, in place.

        Parameters
        ----------
        max_steps, settle_steps, out, record_every
            As for :func:`run_procedure`.
        """
        run_procedure(self.arrays, max_steps, settle_steps, out, record_every)


def step_limits(config: Config) -> tuple[int, int]:
    """Longest run and the settling time after the end, in control steps.

    Parameters
    ----------
    config
        The configuration (``procedure.timeout_s``, ``supervisor.retract_timeout_s``).

    Returns
    -------
    max_steps, settle_steps
        For :func:`run_procedure`.
    """
    ts = config.simulation.control_period_s
    longest = config.procedure.timeout_s + config.supervisor.retract_timeout_s + 1.0
    return round(longest / ts), round(0.5 / ts)


@dataclass
class Detection:
    """When a fault was injected, when the device could first see it, and when the supervisor
    first raised an alarm for it. Latency counts from the first sample it could be seen."""

    fault: Fault
    injected_s: float
    observable_s: float | None
    detected_s: float | None
    latency_samples: int | None

    @property
    def observable(self) -> bool:
        """Whether the fault ever showed (a stall of a stage never driven does not)."""
        return self.observable_s is not None

    def as_dict(self) -> dict[str, Any]:
        """The detection as ``headmotion procedure --json`` prints it.

        Returns
        -------
        dict
            The fault's label and the times.
        """
        return {
            "fault": self.fault.label,
            "injected_s": self.injected_s,
            "observable_s": self.observable_s,
            "detected_s": self.detected_s,
            "latency_samples": self.latency_samples,
        }


@dataclass
class ProcedureResult:
    """The outcome of one simulated procedure."""

    success: bool
    reason: str
    procedure_state: str
    supervisor_state: str
    cause: list[str]
    max_true_force_n: float
    engaged_max_force_n: float
    engaged_min_force_n: float
    engaged_max_relative_mm: float
    engaged_rms_force_error_n: float
    non_finite_commands: int
    out_of_range_commands: int
    duration_s: float
    events: list[ProcedureEvent]
    detections: list[Detection]
    step_times: dict[str, tuple[float, float]]
    timeseries: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, N_RECORD)))

    @property
    def final_state(self) -> str:
        """DONE, or the safe state the supervisor left the device in."""
        if self.supervisor_state != "ARMED":
            return self.supervisor_state
        return self.procedure_state

    def column(self, name: str) -> NDArray[np.float64]:
        """One recorded column by name.

        Parameters
        ----------
        name
            One of :data:`RECORD_COLUMNS`.

        Returns
        -------
        numpy.ndarray
            The column.
        """
        return self.timeseries[:, RECORD_COLUMNS.index(name)]

    def summary(self) -> dict[str, Any]:
        """The result as ``headmotion procedure --json`` prints it.

        Returns
        -------
        dict
            Success, reason, states, events, detections and the truth during (c)-(d).
        """
        return {
            "success": self.success,
            "reason": self.reason,
            "final_state": self.final_state,
            "max_true_force_n": self.max_true_force_n,
            "events": [event.as_dict() for event in self.events],
            "detections": [detection.as_dict() for detection in self.detections],
            "procedure_state": self.procedure_state,
            "supervisor_state": self.supervisor_state,
            "cause": self.cause,
            "engaged": {
                "max_true_force_n": self.engaged_max_force_n,
                "min_true_force_n": self.engaged_min_force_n,
                "max_relative_motion_mm": self.engaged_max_relative_mm,
                "rms_true_force_error_n": self.engaged_rms_force_error_n,
            },
            "non_finite_commands": self.non_finite_commands,
            "out_of_range_commands": self.out_of_range_commands,
            "duration_s": self.duration_s,
        }


def truth_verdict(
    config: Config, verdict: Verdict, summary: NDArray[np.float64]
) -> tuple[bool, str]:
    """Success and reason: the device's own verdict, then the checks only the truth allows.

    Parameters
    ----------
    config
        The configuration (``[procedure]``'s success thresholds).
    verdict
        The device's verdict (:func:`~headmotion.procedure.outcome.device_verdict`).
    summary
        The kernel's :class:`Summary` of the truth.

    Returns
    -------
    success, reason
        Success needs the device's success, steps (c)-(d) run, and the true relative motion
        and contact force within the thresholds during them.
    """
    if not verdict.success:
        return False, verdict.reason
    procedure = config.procedure
    relative = float(summary[SUMMARY.engaged_max_relative])
    low, high = float(summary[SUMMARY.engaged_min_force]), float(summary[SUMMARY.engaged_max_force])
    if summary[SUMMARY.engaged_steps] <= 0:
        return False, "steps (c)-(d) never ran"
    if relative > procedure.relative_motion_max_mm:
        return False, (
            f"true relative motion {relative * 1000:.1f} um beyond "
            f"procedure.relative_motion_max_mm = {procedure.relative_motion_max_mm} mm in (c)-(d)"
        )
    if low < procedure.contact_force_min_n or high > procedure.contact_force_max_n:
        return False, (
            f"true contact force {low:.4f}-{high:.4f} N outside [{procedure.contact_force_min_n}, "
            f"{procedure.contact_force_max_n}] N in (c)-(d)"
        )
    return True, verdict.reason


def interpret(
    config: Config,
    scenario: ProcedureScenario,
    out: ProcedureOutputs,
    timeseries: NDArray[np.float64] | None = None,
) -> ProcedureResult:
    """Turn the kernel's arrays for one procedure into a :class:`ProcedureResult`.

    Parameters
    ----------
    config
        The configuration.
    scenario
        The procedure, its controller state at the end.
    out
        What the kernel wrote for it.
    timeseries
        The recorded rows to keep, if any.

    Returns
    -------
    ProcedureResult
        The outcome.
    """
    ts = config.simulation.control_period_s
    summary, detections = out.summary, out.detections
    verdict = outcome.device_verdict(scenario.arrays.controller_s)
    rows = out.events[: min(int(summary[SUMMARY.events]), out.events.shape[0])]
    end_s = step_time(float(summary[SUMMARY.steps]), ts)
    detection_list = []
    for i, fault in enumerate(scenario.faults):
        seen, step = detections[i, DETECTION.observable], detections[i, DETECTION.detected]
        observable = None if seen < 0.0 else step_time(float(seen), ts)
        detected = None if step == NOT_DETECTED else step_time(float(step), ts)
        latency = None
        if step != NOT_DETECTED:
            latency = int(step) - (int(seen) if seen >= 0.0 else int(step))
        detection_list.append(Detection(fault, fault.time_s, observable, detected, latency))
    success, reason = truth_verdict(config, verdict, summary)
    engaged = summary[SUMMARY.engaged_steps] > 0
    return ProcedureResult(
        success=success,
        reason=reason,
        procedure_state=verdict.procedure_state,
        supervisor_state=verdict.supervisor_state,
        cause=verdict.cause,
        max_true_force_n=float(summary[SUMMARY.max_true_force]),
        engaged_max_force_n=float(summary[SUMMARY.engaged_max_force]),
        engaged_min_force_n=float(summary[SUMMARY.engaged_min_force]),
        engaged_max_relative_mm=float(summary[SUMMARY.engaged_max_relative]),
        engaged_rms_force_error_n=(
            math.sqrt(summary[SUMMARY.engaged_force_error_sq] / summary[SUMMARY.engaged_steps])
            if engaged
            else math.nan
        ),
        non_finite_commands=int(summary[SUMMARY.non_finite_commands]),
        out_of_range_commands=int(summary[SUMMARY.out_of_range_commands]),
        duration_s=end_s,
        events=outcome.events_from_rows(rows, ts),
        detections=detection_list,
        step_times=outcome.step_spans(rows, ts, end_s),
        timeseries=timeseries if timeseries is not None else np.zeros((0, N_RECORD)),
    )


def simulate_procedure(
    config: Config,
    mode: Mode,
    head_motion: HeadMotion,
    fault_list: list[Fault] | tuple[Fault, ...] = (),
    seed: int | None = None,
    record: bool = False,
    record_every: int = 1,
) -> ProcedureResult:
    """Simulate one whole procedure.

    Parameters
    ----------
    config
        The configuration (``[procedure]``, ``[cutter]``, ``[supervisor]`` and the loop).
    mode
        The compensation mode engaged from the touch on (any but ``Mode.NONE``).
    head_motion
        The membrane motion d(t) from the start of the procedure.
    fault_list
        Faults to inject (:func:`~headmotion.plant.faults.parse_fault`).
    seed
        Noise seed; defaults to ``config.simulation.seed``.
    record, record_every
        Whether to keep the time series (:data:`RECORD_COLUMNS`), and its decimation.

    Returns
    -------
    ProcedureResult
        The outcome.

    Raises
    ------
    UserError
        When the procedure does not fit the config's safety limits, or ``mode`` is none.
    """
    scenario = ProcedureScenario.build(config, mode, head_motion, fault_list, seed)
    max_steps, settle_steps = step_limits(config)
    out = procedure_outputs(max_steps, record_every, record)
    scenario.run(max_steps, settle_steps, out, record_every)
    n_rows = (int(out.summary[SUMMARY.steps]) + record_every - 1) // record_every if record else 0
    return interpret(config, scenario, out, out.record[:n_rows])


def run_procedures(
    config: Config,
    scenarios: list[ProcedureScenario],
    chunk_size: int = 64,
    on_chunk: Callable[[int], None] | None = None,
    observe: tuple[float, float] | None = None,
) -> list[ProcedureResult]:
    """Run many procedures on all cores with :func:`run_procedure_batch`, chunk by chunk.

    Parameters
    ----------
    config
        The configuration the procedures share (their step limits).
    scenarios
        The procedures; each is left with its controller's and plant's final states.
    chunk_size
        Procedures per batch.
    on_chunk
        Called with the number of procedures finished after each chunk (a progress bar).
    observe
        ``(still_s, after_fault_s)``: observe each run until it has finished and been still
        for ``still_s``, and at least ``after_fault_s`` after its last fault starts (the
        fault campaign); by default as :func:`step_limits`.

    Returns
    -------
    list of ProcedureResult
        One per procedure, equal to those of :func:`simulate_procedure` one by one.
    """
    max_steps, settle_steps = step_limits(config)
    ts = config.simulation.control_period_s
    results: list[ProcedureResult] = []
    for start in range(0, len(scenarios), chunk_size):
        chunk = scenarios[start : start + chunk_size]
        n = len(chunk)
        min_steps = 0
        if observe is not None:
            settle_steps = round(observe[0] / ts)
            last = max((f.time_s for s in chunk for f in s.faults), default=0.0)
            min_steps = round((last + observe[1]) / ts)
        longest = max(max_steps, min_steps + settle_steps + 1)
        batch = stack_batch([s.arrays for s in chunk])
        out = ProcedureOutputs(
            summary=np.zeros((n, N_SUMMARY)),
            detections=np.zeros((n, faults.MAX_FAULTS, N_DETECTION)),
            events=np.zeros((n, MAX_EVENTS, N_EVENT)),
            record=np.zeros((n, 0, N_RECORD)),
        )
        run_procedure_batch(batch, longest, settle_steps, out, min_steps)
        for i, scenario in enumerate(chunk):
            scenario.arrays = scenario.arrays._replace(
                controller_s=batch.controller_s[i], plant_s=batch.plant_s[i]
            )
            one = ProcedureOutputs(out.summary[i], out.detections[i], out.events[i], out.record[i])
            results.append(interpret(config, scenario, one))
        if on_chunk is not None:
            on_chunk(len(results))
    return results
