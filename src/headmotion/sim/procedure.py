"""Whole procedures in simulation: the device controller against the plant, with faults.

Per control period ``[t_k, t_k+1)``:

1. the sensors read the stage position and the contact force (noise, quantisation), and the
   injected faults corrupt, drop or freeze the readings (:mod:`headmotion.plant.faults`);
2. unless the controller's sample is late (an overrun fault), the device controller
   (:func:`~headmotion.procedure.controller.controller_sample`: supervisor, procedure,
   cascade) turns them into the stage command and the cutter target; a late sample leaves the
   drive holding the previous command;
3. the plant advances as in :mod:`headmotion.sim.kernel` (stage sub-steps with friction, the
   fused membrane update, the head motion plus any startle), the CR mechanism moves, and a
   stalled stage stays where it is.

The kernel also keeps the truth the device cannot see: the true force, the relative motion of
the tube against the membrane during (c)-(d), and, per injected fault, the first sample at
which the supervisor raised an alarm that detects it. It stops a short while after the
procedure has ended and the safe state has settled. :func:`run_procedure_batch` runs many
procedures in parallel; like the simulation kernel, every scenario's noise is a pure function
of its seed, so a batch equals its scenarios run one by one.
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
from headmotion.layout import field_names, packed
from headmotion.plant import faults, stage
from headmotion.plant.faults import Fault
from headmotion.plant.head import PHASORS, HeadMotion, head_rotation
from headmotion.plant.noise import stream_key
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import GLUE, ControllerArrays, controller_sample
from headmotion.sim import kernel, rig
from headmotion.sim.rig import RigArrays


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


class Event(NamedTuple):
    """One row of the event log: field sizes."""

    step: int = 1
    procedure_state: int = 1
    supervisor_state: int = 1
    alarms: int = 1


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
EVENT, N_EVENT = packed(Event)
SUMMARY, N_SUMMARY = packed(Summary)
MAX_EVENTS = 512
NOT_DETECTED = -1.0
NEVER = -2.0
"""``observable`` of a fault that can no longer show."""


@njit(cache=True, inline="always", error_model="numpy")
def finished(sup_mode: int, step: int, ss: NDArray[np.float64]) -> bool:
    """The procedure is over and the device at rest in its final state."""
    if step == steps.DONE:
        return True
    if step != steps.FAILED:
        return False
    if sup_mode == sup.RETRACT:
        return ss[sup.STATE.retract_reference] <= ss[sup.STATE.retract_target]
    return sup_mode != sup.ARMED


@compiled_loop
def run_procedure(
    cp: NDArray[np.float64],
    cs: NDArray[np.float64],
    sp: NDArray[np.float64],
    ss: NDArray[np.float64],
    pp: NDArray[np.float64],
    ps: NDArray[np.float64],
    glue: NDArray[np.float64],
    plant_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    cutter_p: NDArray[np.float64],
    cutter_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    fault_p: NDArray[np.float64],
    fault_s: NDArray[np.float64],
    detect_masks: NDArray[np.float64],
    seed: int,
    max_steps: int,
    settle_steps: int,
    summary: NDArray[np.float64],
    detections: NDArray[np.float64],
    events: NDArray[np.float64],
    record: NDArray[np.float64],
    record_every: int,
) -> None:
    """Run one procedure, in place, until it has ended and settled or ``max_steps``.

    The controller and plant vectors hold the initial state and are left at the final one.
    ``summary`` (length ``N_SUMMARY``) receives the truth, ``detections`` (one row of
    ``N_DETECTION`` per fault slot) the first step the device could see the fault and the
    first step an alarm of the slot's ``detect_masks`` bits was raised at or after its start
    (``NOT_DETECTED`` if never), ``events`` (rows of ``N_EVENT``) the state changes and
    new alarms, and ``record`` (rows of ``N_RECORD``, possibly none) every
    ``record_every``-th step.
    """
    ts = plant_p[kernel.CONTROL_PERIOD]
    n_sub = int(plant_p[kernel.SUBSTEPS])
    stage_p = plant_p[kernel.STAGE : kernel.CONTACT]
    contact_p = plant_p[kernel.CONTACT : kernel.FORCE_SENSOR]
    force_sensor_p = plant_p[kernel.FORCE_SENSOR : kernel.ENCODER]
    encoder_p = plant_p[kernel.ENCODER : kernel.N_PLANT_PARAMS]
    contact_s = plant_s[kernel.CONTACT_STATE : kernel.N_PLANT_STATE]
    key = stream_key(seed)
    n_record = record.shape[0]
    n_faults = int(fault_p[faults.COUNT])
    phasor = np.empty(PHASORS)
    rotation = np.empty(PHASORS)
    loads = np.empty(n_sub)
    head_rotation(head_p, ts / n_sub, rotation)
    for i in range(detections.shape[0]):
        detections[i, DETECTION.observable] = NOT_DETECTED
        detections[i, DETECTION.detected] = NOT_DETECTED
    stall_voltage = sp[sup.PARAMS.stall_voltage]
    stall_window = int(sp[sup.PARAMS.stall_samples])
    driven = np.zeros(detections.shape[0], dtype=np.int64)  # stalled and driven, in a row

    head = 0.0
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
    limit = stage_p[stage.U_LIMIT]
    n_events = 0
    previous_step = -1
    previous_mode = -1
    previous_alarms = 0
    settled = 0
    k = 0
    for k in range(max_steps):
        t = k * ts
        head, true_force, reading, force_valid, measured_position = rig.rig_sense(
            ts,
            contact_p,
            contact_s,
            force_sensor_p,
            encoder_p,
            plant_s,
            head_p,
            head_samples,
            fault_p,
            fault_s,
            phasor,
            key,
            k,
            head,
        )
        position = plant_s[kernel.STAGE_STATE + stage.X]
        max_true = max(max_true, true_force)

        late = faults.late_steps(fault_p, k, ts)
        if late > 0 and k >= skip_until:
            skip_until = k + late
        sampled = k >= skip_until
        # before this sample: a step shows only against readings before it
        history = ss[sup.STATE.history]
        position_seen = ss[sup.STATE.position_seen] != 0.0
        if sampled:
            period = (k - last_sample) * ts  # the device's clock: one period before step 0
            last_sample = k
            command = controller_sample(
                cp,
                cs,
                sp,
                ss,
                pp,
                ps,
                glue,
                measured_position,
                reading,
                True,
                force_valid,
                period,
                cutter_s[0],
                sup.REQUEST_NONE,
            )
            alarms = int(ss[sup.STATE.alarms])
        else:
            alarms = 0
        if not math.isfinite(command):
            non_finite += 1
        elif abs(command) > limit:
            out_of_range += 1
        max_command = max(max_command, abs(command))
        applied = command if glue[GLUE.enable] != 0.0 else 0.0

        step_now = int(ps[steps.STATE.step])
        mode_now = int(ss[sup.STATE.mode])
        stalled = faults.stage_stalled(fault_p, k)
        for i in range(n_faults):
            slot = faults.SLOTS + i * faults.SLOT_SIZE
            start = fault_p[slot + faults.SLOT.start]
            if k < start:
                continue
            if detections[i, DETECTION.observable] == NOT_DETECTED:
                kind = int(fault_p[slot + faults.SLOT.kind])
                seen = True
                seen_at = k
                if kind == faults.STALL:
                    # a stalled stage shows only once driven beyond breakaway as long as the
                    # stall detector needs: shorter, it looks like stiction
                    drive = abs(ss[sup.STATE.command])  # as guarded: before a trip zeroes it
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
            if detections[i, DETECTION.detected] == NOT_DETECTED and alarms & int(detect_masks[i]):
                detections[i, DETECTION.detected] = k
        new_alarms = alarms & ~previous_alarms
        if step_now != previous_step or mode_now != previous_mode or new_alarms:
            if n_events < events.shape[0]:
                events[n_events, EVENT.step] = k
                events[n_events, EVENT.procedure_state] = step_now
                events[n_events, EVENT.supervisor_state] = mode_now
                events[n_events, EVENT.alarms] = new_alarms
            n_events += 1
        previous_step, previous_mode, previous_alarms = step_now, mode_now, alarms

        relative = 0.0
        if steps.engaged_step(step_now) and mode_now == sup.ARMED:
            if first_engaged < 0:
                first_engaged = k
            if engaged == 0:
                engaged_indentation = position - head
            engaged += 1
            relative = (position - head) - engaged_indentation - ps[steps.STATE.offset]
            engaged_relative = max(engaged_relative, abs(relative))
            engaged_max = max(engaged_max, true_force)
            engaged_min = min(engaged_min, true_force)
            engaged_error_sq += (true_force - ps[steps.STATE.setpoint]) ** 2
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
                record[row, RECORD.force_reference_n] = ps[steps.STATE.setpoint]
                record[row, RECORD.d_hat_mm] = cs[cascade.STATE.disturbance_estimate]
                record[row, RECORD.u_v] = applied
                record[row, RECORD.cutter_mm] = cutter_s[0]
                record[row, RECORD.procedure_state] = step_now
                record[row, RECORD.supervisor_state] = mode_now
                record[row, RECORD.alarms] = alarms
                record[row, RECORD.accepted] = glue[GLUE.accepted]
                record[row, RECORD.relative_motion_mm] = relative

        if finished(mode_now, step_now, ss):
            settled += 1
            if settled > settle_steps:
                break
        else:
            settled = 0

        head = rig.rig_advance(
            ts,
            n_sub,
            stage_p,
            contact_p,
            contact_s,
            plant_s,
            cutter_p,
            cutter_s,
            head_p,
            head_samples,
            fault_p,
            phasor,
            rotation,
            loads,
            applied,
            glue[GLUE.cutter_target],
            k,
            head,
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
    cp: NDArray[np.float64],
    cs: NDArray[np.float64],
    sp: NDArray[np.float64],
    ss: NDArray[np.float64],
    pp: NDArray[np.float64],
    ps: NDArray[np.float64],
    glue: NDArray[np.float64],
    plant_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    cutter_p: NDArray[np.float64],
    cutter_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    fault_p: NDArray[np.float64],
    fault_s: NDArray[np.float64],
    detect_masks: NDArray[np.float64],
    seeds: NDArray[np.int64],
    max_steps: int,
    settle_steps: int,
    summary: NDArray[np.float64],
    detections: NDArray[np.float64],
    events: NDArray[np.float64],
) -> None:
    """Run many procedures (one per row of the 2-D arrays, ``events`` 3-D) in parallel."""
    empty = np.zeros((0, N_RECORD))
    for i in prange(cp.shape[0]):
        run_procedure(
            cp[i],
            cs[i],
            sp[i],
            ss[i],
            pp[i],
            ps[i],
            glue[i],
            plant_p[i],
            plant_s[i],
            cutter_p[i],
            cutter_s[i],
            head_p[i],
            head_samples[i],
            fault_p[i],
            fault_s[i],
            detect_masks[i],
            seeds[i],
            max_steps,
            settle_steps,
            summary[i],
            detections[i],
            events[i],
            empty,
            1,
        )


@dataclass
class ProcedureScenario:
    """Everything :func:`run_procedure` needs for one procedure, as plain arrays."""

    controller: ControllerArrays
    plant_p: NDArray[np.float64]
    plant_s: NDArray[np.float64]
    cutter_p: NDArray[np.float64]
    cutter_s: NDArray[np.float64]
    head_p: NDArray[np.float64]
    head_samples: NDArray[np.float64]
    fault_p: NDArray[np.float64]
    fault_s: NDArray[np.float64]
    detect_masks: NDArray[np.float64]
    seed: int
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
        """A procedure starting at rest ``procedure.initial_gap_mm`` short of the membrane.

        Raises
        ------
        UserError
            When the procedure does not fit the config's safety limits, or ``mode`` is none.
        """
        rig_arrays = RigArrays.build(config, head_motion, fault_list, seed)
        controller = ControllerArrays.build(config, mode, rig_arrays.encoder_reading())
        masks = np.zeros(faults.MAX_FAULTS)
        for i, fault in enumerate(fault_list):
            masks[i] = sup.DETECTED_BY[fault.kind]
        return cls(
            controller=controller,
            plant_p=rig_arrays.plant_p,
            plant_s=rig_arrays.plant_s,
            cutter_p=rig_arrays.cutter_p,
            cutter_s=rig_arrays.cutter_s,
            head_p=rig_arrays.head_p,
            head_samples=rig_arrays.head_samples,
            fault_p=rig_arrays.fault_p,
            fault_s=rig_arrays.fault_s,
            detect_masks=masks,
            seed=rig_arrays.seed,
            faults=tuple(fault_list),
        )

    def run(
        self,
        max_steps: int,
        settle_steps: int,
        summary: NDArray[np.float64],
        detections: NDArray[np.float64],
        events: NDArray[np.float64],
        record: NDArray[np.float64],
        record_every: int = 1,
    ) -> None:
        """Run :func:`run_procedure` on this scenario's arrays, in place."""
        c = self.controller
        run_procedure(
            c.cascade_p,
            c.cascade_s,
            c.supervisor_p,
            c.supervisor_s,
            c.procedure_p,
            c.procedure_s,
            c.glue,
            self.plant_p,
            self.plant_s,
            self.cutter_p,
            self.cutter_s,
            self.head_p,
            self.head_samples,
            self.fault_p,
            self.fault_s,
            self.detect_masks,
            self.seed,
            max_steps,
            settle_steps,
            summary,
            detections,
            events,
            record,
            record_every,
        )


def step_limits(config: Config) -> tuple[int, int]:
    """Longest run and the settling time after the end, in control steps."""
    ts = config.simulation.control_period_s
    longest = config.procedure.timeout_s + config.supervisor.retract_timeout_s + 1.0
    return round(longest / ts), round(0.5 / ts)


@dataclass
class ProcedureEvent:
    """A change of state or a new alarm."""

    t_s: float
    state: str
    alarm: str

    def as_dict(self) -> dict[str, Any]:
        """The event as ``headmotion procedure --json`` prints it."""
        return {"t_s": self.t_s, "state": self.state, "alarm": self.alarm}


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
        """The detection as ``headmotion procedure --json`` prints it."""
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
        """One recorded column by name (see :data:`RECORD_COLUMNS`)."""
        return self.timeseries[:, RECORD_COLUMNS.index(name)]

    def summary(self) -> dict[str, Any]:
        """The result as ``headmotion procedure --json`` prints it."""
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


def step_time(steps: float, ts: float) -> float:
    """The time of ``steps`` control periods of ``ts`` s, as the nearest double to the decimal
    (``steps / rate`` for a whole rate in Hz): 45 periods of 1 ms are 0.045 s, not the
    0.045000000000000005 that ``45 * 0.001`` gives."""
    rate = round(1.0 / ts)
    return steps / rate if rate * ts == 1.0 else steps * ts


def interpret(
    config: Config,
    scenario: ProcedureScenario,
    summary: NDArray[np.float64],
    detections: NDArray[np.float64],
    events: NDArray[np.float64],
    timeseries: NDArray[np.float64] | None = None,
) -> ProcedureResult:
    """Turn the kernel's arrays for one procedure into a :class:`ProcedureResult`."""
    ts = config.simulation.control_period_s
    ps = scenario.controller.procedure_s
    ss = scenario.controller.supervisor_s
    procedure_state = steps.STATE_NAMES[int(ps[steps.STATE.step])]
    supervisor_state = sup.MODE_NAMES[int(ss[sup.STATE.mode])]
    cause = sup.alarm_names(int(ss[sup.STATE.cause]))
    n_events = min(int(summary[SUMMARY.events]), events.shape[0])
    event_list = []
    step_times: dict[str, list[float]] = {}
    for row in events[:n_events]:
        t = step_time(float(row[EVENT.step]), ts)
        state = int(row[EVENT.procedure_state])
        mode = int(row[EVENT.supervisor_state])
        name = steps.STATE_NAMES[state] if mode == sup.ARMED else sup.MODE_NAMES[mode]
        event_list.append(
            ProcedureEvent(t, name, ",".join(sup.alarm_names(int(row[EVENT.alarms]))))
        )
        letter = steps.STEP_LETTERS[state]
        if letter and mode == sup.ARMED:
            step_times.setdefault(letter, [t, t])
    end_s = step_time(float(summary[SUMMARY.steps]), ts)
    # each step lasts from its first event to the next step's first event
    letters = sorted(step_times)
    spans = {}
    for i, letter in enumerate(letters):
        start = step_times[letter][0]
        stop = step_times[letters[i + 1]][0] if i + 1 < len(letters) else end_s
        spans[letter] = (start, stop)
    detection_list = []
    for i, fault in enumerate(scenario.faults):
        seen, step = detections[i, DETECTION.observable], detections[i, DETECTION.detected]
        observable = None if seen < 0.0 else step_time(float(seen), ts)
        detected = None if step == NOT_DETECTED else step_time(float(step), ts)
        latency = None
        if step != NOT_DETECTED:
            latency = int(step) - (int(seen) if seen >= 0.0 else int(step))
        detection_list.append(Detection(fault, fault.time_s, observable, detected, latency))

    procedure = config.procedure
    done = procedure_state == "DONE"
    device_ok = ps[steps.STATE.success] != 0.0
    engaged = summary[SUMMARY.engaged_steps] > 0
    relative = float(summary[SUMMARY.engaged_max_relative])
    low, high = float(summary[SUMMARY.engaged_min_force]), float(summary[SUMMARY.engaged_max_force])
    if not done:
        code = int(ps[steps.STATE.reason])
        reason = steps.REASONS[code]
        if code == steps.REASON_SAFETY and cause:
            reason += f": {', '.join(cause)}"
        success = False
    elif not device_ok:
        reason = "the device's own success criteria were broken during (c)-(d)"
        success = False
    elif not engaged:
        reason = "steps (c)-(d) never ran"
        success = False
    elif relative > procedure.relative_motion_max_mm:
        reason = (
            f"true relative motion {relative * 1000:.1f} um beyond "
            f"procedure.relative_motion_max_mm = {procedure.relative_motion_max_mm} mm in (c)-(d)"
        )
        success = False
    elif low < procedure.contact_force_min_n or high > procedure.contact_force_max_n:
        reason = (
            f"true contact force {low:.4f}-{high:.4f} N outside [{procedure.contact_force_min_n}, "
            f"{procedure.contact_force_max_n}] N in (c)-(d)"
        )
        success = False
    else:
        reason = steps.REASONS[steps.REASON_NONE]
        success = True
    return ProcedureResult(
        success=success,
        reason=reason,
        procedure_state=procedure_state,
        supervisor_state=supervisor_state,
        cause=cause,
        max_true_force_n=float(summary[SUMMARY.max_true_force]),
        engaged_max_force_n=high,
        engaged_min_force_n=low,
        engaged_max_relative_mm=relative,
        engaged_rms_force_error_n=(
            math.sqrt(summary[SUMMARY.engaged_force_error_sq] / summary[SUMMARY.engaged_steps])
            if engaged
            else math.nan
        ),
        non_finite_commands=int(summary[SUMMARY.non_finite_commands]),
        out_of_range_commands=int(summary[SUMMARY.out_of_range_commands]),
        duration_s=end_s,
        events=event_list,
        detections=detection_list,
        step_times=spans,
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
        The compensation mode engaged from the touch on: ``Mode.FORCE`` or ``Mode.FORCE_DOB``.
    head_motion
        The membrane motion d(t) from the start of the procedure.
    fault_list
        Faults to inject (:func:`~headmotion.plant.faults.parse_fault`).
    seed
        Noise seed; defaults to ``config.simulation.seed``.
    record, record_every
        Whether to keep the time series (:data:`RECORD_COLUMNS`), and its decimation.
    """
    scenario = ProcedureScenario.build(config, mode, head_motion, fault_list, seed)
    max_steps, settle_steps = step_limits(config)
    rows = (max_steps + record_every - 1) // record_every if record else 0
    timeseries = np.zeros((rows, N_RECORD))
    summary = np.zeros(N_SUMMARY)
    detections = np.zeros((faults.MAX_FAULTS, N_DETECTION))
    events = np.zeros((MAX_EVENTS, N_EVENT))
    scenario.run(max_steps, settle_steps, summary, detections, events, timeseries, record_every)
    n_rows = (int(summary[SUMMARY.steps]) + record_every - 1) // record_every if record else 0
    return interpret(config, scenario, summary, detections, events, timeseries[:n_rows])


def run_procedures(
    config: Config,
    scenarios: list[ProcedureScenario],
    chunk_size: int = 64,
    on_chunk: Callable[[int], None] | None = None,
) -> list[ProcedureResult]:
    """Run many procedures on all cores with :func:`run_procedure_batch`, chunk by chunk.

    ``on_chunk`` is called with the number of procedures finished after each chunk (for a
    progress bar). The results equal those of :func:`simulate_procedure` one by one.
    """
    max_steps, settle_steps = step_limits(config)
    results: list[ProcedureResult] = []
    for start in range(0, len(scenarios), chunk_size):
        chunk = scenarios[start : start + chunk_size]
        n = len(chunk)
        width = max(len(s.head_samples) for s in chunk)

        def stack(values: list[NDArray[np.float64]]) -> NDArray[np.float64]:
            return np.ascontiguousarray(np.stack(values))

        heads = np.zeros((n, width))
        for i, scenario in enumerate(chunk):
            heads[i, : len(scenario.head_samples)] = scenario.head_samples
        controller = {
            name: stack([getattr(s.controller, name) for s in chunk])
            for name in ControllerArrays.__dataclass_fields__
        }
        plant = {
            name: stack([getattr(s, name) for s in chunk])
            for name in ("plant_p", "plant_s", "cutter_p", "cutter_s", "head_p")
        }
        fault_arrays = {
            name: stack([getattr(s, name) for s in chunk])
            for name in ("fault_p", "fault_s", "detect_masks")
        }
        summary = np.zeros((n, N_SUMMARY))
        detections = np.zeros((n, faults.MAX_FAULTS, N_DETECTION))
        events = np.zeros((n, MAX_EVENTS, N_EVENT))
        run_procedure_batch(
            controller["cascade_p"],
            controller["cascade_s"],
            controller["supervisor_p"],
            controller["supervisor_s"],
            controller["procedure_p"],
            controller["procedure_s"],
            controller["glue"],
            plant["plant_p"],
            plant["plant_s"],
            plant["cutter_p"],
            plant["cutter_s"],
            plant["head_p"],
            heads,
            fault_arrays["fault_p"],
            fault_arrays["fault_s"],
            fault_arrays["detect_masks"],
            np.array([s.seed for s in chunk], dtype=np.int64),
            max_steps,
            settle_steps,
            summary,
            detections,
            events,
        )
        for i, scenario in enumerate(chunk):
            for name in ControllerArrays.__dataclass_fields__:
                setattr(scenario.controller, name, controller[name][i])
            results.append(interpret(config, scenario, summary[i], detections[i], events[i]))
        if on_chunk is not None:
            on_chunk(len(results))
    return results
