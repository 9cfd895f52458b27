"""The simulated rig: the plant, its sensors, the cutter mechanism and injected faults, period by
period.

Two per-sample functions split one control period ``[t_k, t_k+1)`` at the controller:

* :func:`rig_sense` reads the sensors at ``t_k`` (noise, quantisation, faults) and returns the
  readings the device would send, with the truth beside them;
* :func:`rig_advance` applies the command over the period: the stage sub-step by sub-step
  (friction, a stall), the fused membrane update, the head motion with any startle, and the
  CR mechanism.

The procedure kernel (:mod:`headmotion.sim.procedure`) calls them inline around the device
controller, and ``headmotion device-sim`` calls them through :func:`rig_period` in real time:
the same compiled plant on both sides of the wire. Scratch for the head's phasors and the
sub-step loads is passed in (:class:`RigScratch`), and the blocks' slices of the plant vectors
are made once by the caller, so that nothing is allocated or reference-counted per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.config import MAX_PLANT_SUBSTEPS, Config
from headmotion.plant import contact, cutter, faults, sensors, stage
from headmotion.plant.contact import MembraneModel
from headmotion.plant.cutter import CutterModel
from headmotion.plant.faults import Fault, pack_faults
from headmotion.plant.head import PHASORS, HeadMotion, head_advance, head_rotation, head_start
from headmotion.plant.noise import keyed_normal_pair, keyed_standard_normal
from headmotion.sim import kernel
from headmotion.sim.kernel import HEAD_RESYNC_STEPS
from headmotion.sim.scenario import plant_params


@dataclass
class RigArrays:
    """A rig's vectors: plant, CR mechanism, head program and fault list, as plain arrays."""

    plant_p: NDArray[np.float64]
    plant_s: NDArray[np.float64]
    cutter_p: NDArray[np.float64]
    cutter_s: NDArray[np.float64]
    head_p: NDArray[np.float64]
    head_samples: NDArray[np.float64]
    fault_p: NDArray[np.float64]
    fault_s: NDArray[np.float64]
    seed: int

    @classmethod
    def build(
        cls,
        config: Config,
        head_motion: HeadMotion,
        fault_list: list[Fault] | tuple[Fault, ...] = (),
        seed: int | None = None,
    ) -> RigArrays:
        """The rig at rest ``procedure.initial_gap_mm`` short of the membrane, the cutter in
        the tube; the noise stream of ``seed`` (default ``simulation.seed``)."""
        ts = config.simulation.control_period_s
        head_p, head_samples = head_motion.program(ts)
        position0 = float(head_motion.position(np.zeros(1))[0]) - config.procedure.initial_gap_mm
        plant_s = np.zeros(kernel.N_PLANT_STATE)
        plant_s[kernel.STAGE_STATE + stage.X] = position0
        membrane = MembraneModel.from_config(config)
        plant_s[kernel.CONTACT_STATE : kernel.N_PLANT_STATE] = membrane.initial_state(0.0)
        return cls(
            plant_p=plant_params(config),
            plant_s=plant_s,
            cutter_p=CutterModel.from_config(config).params(),
            cutter_s=np.full(cutter.N_STATE, config.cutter.in_tube_mm),
            head_p=head_p,
            head_samples=head_samples,
            fault_p=pack_faults(list(fault_list), ts),
            fault_s=np.zeros(faults.N_STATE),
            seed=config.simulation.seed if seed is None else seed,
        )

    def encoder_reading(self) -> float:
        """The encoder's noise-free reading of the start position (mm)."""
        encoder = self.plant_p[kernel.ENCODER : kernel.N_PLANT_PARAMS]
        position = float(self.plant_s[kernel.STAGE_STATE + stage.X])
        return float(sensors.sensor_reading(encoder, position, 0.0))


@dataclass
class RigScratch:
    """Per-rig scratch arrays: the head's phasors and rotations, and the sub-step loads."""

    phasor: NDArray[np.float64]
    rotation: NDArray[np.float64]
    loads: NDArray[np.float64]

    @classmethod
    def for_program(cls, plant_p: NDArray[np.float64], head_p: NDArray[np.float64]) -> RigScratch:
        """Scratch for a plant and head program; the rotations are computed once here."""
        scratch = cls(np.zeros(PHASORS), np.zeros(PHASORS), np.zeros(MAX_PLANT_SUBSTEPS))
        h = plant_p[kernel.CONTROL_PERIOD] / plant_p[kernel.SUBSTEPS]
        head_rotation(head_p, h, scratch.rotation)
        return scratch


@njit(cache=True, inline="always", error_model="numpy")
def rig_sense(
    ts: float,
    contact_p: NDArray[np.float64],
    contact_s: NDArray[np.float64],
    force_sensor_p: NDArray[np.float64],
    encoder_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    fault_p: NDArray[np.float64],
    fault_s: NDArray[np.float64],
    phasor: NDArray[np.float64],
    key: np.uint64,
    k: int,
    head: float,
) -> tuple[float, float, float, bool, float]:
    """The rig at the start of period ``k`` (of ``ts`` s), ``head`` the membrane there (mm).

    Returns the head (re-synchronised every ``HEAD_RESYNC_STEPS``), the true contact force
    (N), the force reading and whether it arrived, and the encoder reading (mm). The blocks'
    vectors come in as slices the caller makes once, outside the loop.
    """
    t = k * ts
    if k % HEAD_RESYNC_STEPS == 0:  # otherwise the last sub-step's rotation is at t
        head = head_start(head_p, head_samples, t, phasor) + faults.head_offset(fault_p, t)
    position = plant_s[kernel.STAGE_STATE + stage.X]
    true_force = contact.contact_force(contact_p, contact_s, position - head)
    noise_force = noise_position = 0.0
    if encoder_p[sensors.NOISE_STD] != 0.0:
        noise_force, noise_position = keyed_normal_pair(key, k)
    elif force_sensor_p[sensors.NOISE_STD] != 0.0:  # the same force draw, without the other
        noise_force = keyed_standard_normal(key, k)
    reading = sensors.sensor_reading(force_sensor_p, true_force, noise_force)
    reading, force_valid = faults.force_fault(fault_p, fault_s, k, reading)
    measured = sensors.sensor_reading(encoder_p, position, noise_position)
    return head, true_force, reading, force_valid, faults.position_fault(fault_p, k, measured)


@njit(cache=True, inline="always", error_model="numpy")
def rig_advance(
    ts: float,
    n_sub: int,
    stage_p: NDArray[np.float64],
    contact_p: NDArray[np.float64],
    contact_s: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    cutter_p: NDArray[np.float64],
    cutter_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    fault_p: NDArray[np.float64],
    phasor: NDArray[np.float64],
    rotation: NDArray[np.float64],
    loads: NDArray[np.float64],
    command: float,
    cutter_target: float,
    k: int,
    head: float,
) -> float:
    """Apply ``command`` (V) and ``cutter_target`` (mm) over period ``k``; returns the head at
    its end (mm). A stalled stage stays where it is.

    The stage needs every sub-step (friction); the membrane, linear in its load, takes the
    period's sub-step loads in one fused update.
    """
    h = ts / n_sub
    t = k * ts
    position = plant_s[kernel.STAGE_STATE + stage.X]
    velocity = plant_s[kernel.STAGE_STATE + stage.V]
    cutter.cutter_step(cutter_p, cutter_s, cutter_target)
    stalled = faults.stage_stalled(fault_p, k)
    for j in range(n_sub):
        indentation_start = position - head
        if stalled:
            velocity = 0.0
        else:
            position, velocity = stage.stage_substep(stage_p, position, velocity, command)
        t_sub = t + (j + 1) * h
        head = head_advance(head_p, head_samples, t_sub, phasor, rotation)
        head += faults.head_offset(fault_p, t_sub)
        loads[j] = contact.membrane_load(contact_p, 0.5 * (indentation_start + position - head))
    contact.contact_period(contact_p, contact_s, loads)
    plant_s[kernel.STAGE_STATE + stage.X] = position
    plant_s[kernel.STAGE_STATE + stage.V] = velocity
    return head


@compiled_loop
def rig_period(
    plant_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    cutter_p: NDArray[np.float64],
    cutter_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    fault_p: NDArray[np.float64],
    fault_s: NDArray[np.float64],
    phasor: NDArray[np.float64],
    rotation: NDArray[np.float64],
    loads: NDArray[np.float64],
    key: np.uint64,
    k: int,
    command: float,
    cutter_target: float,
    out: NDArray[np.float64],
) -> None:
    """One real-time period of the simulated device: advance period ``k - 1`` with the
    command, then sense at ``k``.

    ``out`` holds ``[head, true force, force reading, force valid, encoder reading]``; its
    ``head`` entry carries the membrane position from call to call (call with ``k = 0`` to
    start).
    """
    ts = plant_p[kernel.CONTROL_PERIOD]
    stage_p = plant_p[kernel.STAGE : kernel.CONTACT]
    contact_p = plant_p[kernel.CONTACT : kernel.FORCE_SENSOR]
    force_sensor_p = plant_p[kernel.FORCE_SENSOR : kernel.ENCODER]
    encoder_p = plant_p[kernel.ENCODER : kernel.N_PLANT_PARAMS]
    contact_s = plant_s[kernel.CONTACT_STATE : kernel.N_PLANT_STATE]
    head = out[0]
    if k > 0:
        head = rig_advance(
            ts,
            int(plant_p[kernel.SUBSTEPS]),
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
            command,
            cutter_target,
            k - 1,
            head,
        )
    head, true_force, reading, valid, position = rig_sense(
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
    out[0] = head
    out[1] = true_force
    out[2] = reading
    out[3] = 1.0 if valid else 0.0
    out[4] = position
