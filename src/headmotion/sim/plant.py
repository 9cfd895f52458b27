"""The plant, once: its layout, its parameters, its initial states and its per-period step.

The plant is everything the controller acts on and senses: the stage, the membrane contact,
the force sensor and the encoder, the CR mechanism, the head motion and the device-side
faults. Its blocks are nested in one parameter vector (:class:`PlantParams`) and one state
vector (:class:`PlantState`), each block reached by its base offset; the head's recorded
samples, of any length, come beside them (:class:`PlantArrays`).

One control period ``[t_k, t_k+1)`` is split at the controller:

* :func:`plant_sense` reads the sensors at ``t_k`` (noise, quantisation, and with faults
  their corruptions) and returns the readings the device would send, with the truth beside
  them;
* :func:`plant_advance` applies the command over the period: the CR mechanism moves, then
  the stage sub-step by sub-step (friction, a stall) with the head motion and any startle,
  and the membrane from each sub-step's load, the mean of the indentation at its start and
  end (second-order accurate for a smoothly varying indentation): in one fused update while
  the tube stays on it, sub-step by sub-step through a release, a free surface and a
  re-contact (:mod:`headmotion.plant.contact`).

Every simulator calls these two: the simulation kernel (:mod:`headmotion.sim.kernel`, with
faults off at compile time: it has none to inject), the procedure kernel
(:mod:`headmotion.sim.procedure`) around the device controller, and the simulated devices of
the runtime (:mod:`headmotion.runtime.devicesim`) through :func:`plant_period`, one real-time
period per call. The same compiled plant is on both sides of the wire. Scratch (the head's
phasors, the sub-step loads) is part of the state, so nothing is allocated per sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.config import Config
from headmotion.layout import packed, span
from headmotion.plant import contact, cutter, faults, head, sensors, stage
from headmotion.plant.contact import MembraneModel
from headmotion.plant.cutter import CutterModel
from headmotion.plant.faults import Fault, pack_faults
from headmotion.plant.head import HeadMotion
from headmotion.plant.noise import keyed_normal_pair, keyed_standard_normal, splitmix64
from headmotion.plant.sensors import SensorModel
from headmotion.plant.stage import StageModel

SECOND_STREAM = np.uint64(0x5EC0_5E45_0F0C_E5ED)
"""Mixed into the noise key for the second force channel's own stream."""
HEAD_RESYNC_STEPS = 1000
"""Head-motion phasors are recomputed exactly this often (control steps); in between they
rotate, drifting by about 1e-13 over that span."""


class PlantParams(NamedTuple):
    """Parameter layout of the plant: its blocks, nested (see :mod:`headmotion.layout`)."""

    control_period: int = 1  # Ts, s
    substeps: int = 1  # plant sub-steps per control period
    stage: int = stage.N_PARAMS
    contact: int = contact.N_PARAMS
    force_sensor: int = sensors.N_PARAMS
    encoder: int = sensors.N_PARAMS
    second_sensor: int = sensors.N_PARAMS  # the second, diverse force channel
    second_enabled: int = 1  # 1 when it is fitted (safety.second_sensor)
    cutter: int = cutter.N_PARAMS
    head: int = head.N_PARAMS  # the head-motion program, with its sub-step rotations
    faults: int = faults.N_PARAMS  # the device-side faults (none in the simulation kernel)


class PlantState(NamedTuple):
    """State layout of the plant: field sizes. The last sample sensed comes first."""

    head_position: int = 1  # d at the start of the present period, mm
    true_force: int = 1  # out: the contact force at that instant, N
    force_reading: int = 1  # out: the force sensor's reading as sent, N
    force_valid: int = 1  # out: 1 when the force reading arrived
    encoder_reading: int = 1  # out: the encoder's reading as sent, mm
    encoder_valid: int = 1  # out: 1 when the encoder reading arrived
    second_reading: int = 1  # out: the second force channel's reading, N (NaN if none)
    stage: int = stage.N_STATE
    contact: int = contact.N_STATE
    cutter: int = cutter.N_STATE
    head: int = head.N_STATE
    faults: int = faults.N_STATE


PARAMS, N_PARAMS = packed(PlantParams)
STATE, N_STATE = packed(PlantState)
POSITION = STATE.stage + stage.STATE.position
"""Where the stage position lies in the plant state."""
VELOCITY = STATE.stage + stage.STATE.velocity
"""Where the stage velocity lies in the plant state."""
CUTTER = STATE.cutter + cutter.STATE.position
"""Where the CR mechanism's position lies in the plant state."""


class PlantArrays(NamedTuple):
    """A plant's vectors: parameters, state and the head motion's recorded samples."""

    params: NDArray[np.float64]
    state: NDArray[np.float64]
    head_samples: NDArray[np.float64]


def plant_params(
    config: Config,
    head_program: NDArray[np.float64],
    fault_list: list[Fault] | tuple[Fault, ...] = (),
) -> NDArray[np.float64]:
    """The packed plant parameters of ``config``.

    Parameters
    ----------
    config
        The configuration: stage, membrane, sensors, cutter and the control period.
    head_program
        The head motion's parameter vector (:meth:`~headmotion.plant.head.HeadMotion.program`).
    fault_list
        Device-side faults to inject.

    Returns
    -------
    numpy.ndarray
        :class:`PlantParams`, with the head's phasor rotations for the sub-step.

    Raises
    ------
    UserError
        When there are more faults than :data:`~headmotion.plant.faults.MAX_FAULTS`.
    """
    ts = config.simulation.control_period_s
    substeps = config.simulation.plant_substeps
    p = np.zeros(N_PARAMS)
    p[PARAMS.control_period] = ts
    p[PARAMS.substeps] = substeps
    p[span(PlantParams, "stage")] = StageModel.from_config(config).params()
    p[span(PlantParams, "contact")] = MembraneModel.from_config(config).params()
    p[span(PlantParams, "force_sensor")] = SensorModel.force_sensor(config).params()
    p[span(PlantParams, "encoder")] = SensorModel.encoder(config).params()
    p[span(PlantParams, "second_sensor")] = SensorModel.second_force_sensor(config).params()
    p[PARAMS.second_enabled] = 1.0 if config.safety.second_sensor else 0.0
    p[span(PlantParams, "cutter")] = CutterModel.from_config(config).params()
    p[span(PlantParams, "head")] = head_program
    p[span(PlantParams, "faults")] = pack_faults(list(fault_list), ts)
    head.head_rotation(p, ts / substeps, PARAMS.head)
    return p


def plant_state(config: Config, position: float, indentation: float) -> NDArray[np.float64]:
    """The plant at rest: the stage at ``position``, the membrane settled under
    ``indentation``, the cutter just inside the tube.

    Parameters
    ----------
    config
        The configuration.
    position
        The stage position, mm.
    indentation
        The constant indentation ``x - d`` the membrane has settled under, mm (0 out of
        contact).

    Returns
    -------
    numpy.ndarray
        :class:`PlantState`.
    """
    s = np.zeros(N_STATE)
    s[span(PlantState, "stage")] = StageModel.initial_state(position)
    s[span(PlantState, "contact")] = MembraneModel.from_config(config).initial_state(indentation)
    s[STATE.cutter + cutter.STATE.position] = config.cutter.in_tube_mm
    return s


def build_plant(
    config: Config,
    head_motion: HeadMotion,
    position: float,
    indentation: float,
    fault_list: list[Fault] | tuple[Fault, ...] = (),
) -> PlantArrays:
    """The plant of ``config`` at rest, with a head motion and device-side faults.

    Parameters
    ----------
    config
        The configuration.
    head_motion
        The membrane motion d(t).
    position, indentation
        The stage position and the membrane's settled indentation, mm (:func:`plant_state`).
    fault_list
        Device-side faults to inject.

    Returns
    -------
    PlantArrays
        The plant's vectors.
    """
    program, samples = head_motion.program(config.simulation.control_period_s)
    return PlantArrays(
        plant_params(config, program, fault_list),
        plant_state(config, position, indentation),
        samples,
    )


def encoder_reading(p: NDArray[np.float64], s: NDArray[np.float64]) -> float:
    """The encoder's noise-free reading of the stage position now.

    Parameters
    ----------
    p, s
        The plant's vectors.

    Returns
    -------
    float
        The reading, mm.
    """
    return float(sensors.sensor_reading(p, float(s[POSITION]), 0.0, PARAMS.encoder))


def force_reading(p: NDArray[np.float64], true_force: float) -> float:
    """The force sensor's noise-free reading of ``true_force`` (N).

    Parameters
    ----------
    p
        The plant's parameters.
    true_force
        The contact force, N.

    Returns
    -------
    float
        The reading, N.
    """
    return float(sensors.sensor_reading(p, true_force, 0.0, PARAMS.force_sensor))


@njit(cache=True, inline="always", error_model="numpy")
def plant_sense(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    samples: NDArray[np.float64],
    key: np.uint64,
    k: int,
    with_faults: bool,
) -> tuple[float, float, float, bool, float]:
    """The plant at the start of period ``k``: the head, the truth and the readings.

    Parameters
    ----------
    p, s, samples
        The plant's vectors (:class:`PlantArrays`); the head's phasors, the fault state and
        the sensed sample (the first fields of :class:`PlantState`) are written.
    key
        The noise stream's key (:func:`~headmotion.plant.noise.stream_key`).
    k
        The control step.
    with_faults
        Apply the device-side faults (a compile-time constant in each kernel).

    Returns
    -------
    head, true_force, force_reading, force_valid, encoder_reading
        The membrane position (mm; re-synchronised every :data:`HEAD_RESYNC_STEPS`), the true
        contact force (N), the force reading (N) and whether it arrived, and the encoder
        reading (mm); whether the encoder reading arrived is left in the state
        (``encoder_valid``).
    """
    t = k * p[PARAMS.control_period]
    head_now = s[STATE.head_position]
    if k % HEAD_RESYNC_STEPS == 0:  # otherwise the last sub-step's rotation is at t
        head_now = head.head_start(p, samples, t, s, PARAMS.head, STATE.head)
        if with_faults:
            head_now += faults.head_offset(p, t, PARAMS.faults)
    position = s[POSITION]
    true_force = contact.contact_force(p, s, position - head_now, PARAMS.contact, STATE.contact)
    noise_force = noise_position = 0.0
    if p[PARAMS.encoder + sensors.PARAMS.noise_std] != 0.0:
        noise_force, noise_position = keyed_normal_pair(key, k)
    elif p[PARAMS.force_sensor + sensors.PARAMS.noise_std] != 0.0:
        noise_force = keyed_standard_normal(key, k)  # the same draw, without the unused other
    reading = sensors.sensor_reading(p, true_force, noise_force, PARAMS.force_sensor)
    force_valid = True
    encoder_valid = True
    if with_faults:
        clean = true_force + p[PARAMS.force_sensor + sensors.PARAMS.bias]
        reading, force_valid = faults.force_fault(
            p, s, k, reading, clean, PARAMS.faults, STATE.faults
        )
    measured = sensors.sensor_reading(p, position, noise_position, PARAMS.encoder)
    if with_faults:
        measured, encoder_valid = faults.position_fault(
            p, s, k, measured, PARAMS.faults, STATE.faults
        )
    s[STATE.head_position] = head_now
    s[STATE.true_force] = true_force
    s[STATE.force_reading] = reading
    s[STATE.force_valid] = 1.0 if force_valid else 0.0
    s[STATE.encoder_reading] = measured
    s[STATE.encoder_valid] = 1.0 if encoder_valid else 0.0
    second = math.nan
    if p[PARAMS.second_enabled] != 0.0:  # its own noise: an independent stream
        draw = keyed_standard_normal(splitmix64(key ^ SECOND_STREAM), k)
        second = sensors.sensor_reading(p, true_force, draw, PARAMS.second_sensor)
    s[STATE.second_reading] = second
    return head_now, true_force, reading, force_valid, measured


@njit(cache=True, inline="always", error_model="numpy")
def plant_advance(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    samples: NDArray[np.float64],
    command: float,
    cutter_target: float,
    k: int,
    with_faults: bool,
) -> float:
    """Apply ``command`` and ``cutter_target`` over period ``k``.

    The stage needs every sub-step (friction); the membrane takes the period's sub-step loads
    and end indentations (:func:`~headmotion.plant.contact.contact_period`). A stalled stage
    stays where it is.

    Parameters
    ----------
    p, s, samples
        The plant's vectors (:class:`PlantArrays`); ``s`` is advanced to the end of the
        period.
    command
        The stage command held over the period, V.
    cutter_target
        The CR mechanism's target, mm.
    k
        The control step.
    with_faults
        Apply the device-side faults (a compile-time constant in each kernel).

    Returns
    -------
    float
        The head at the end of the period, mm.
    """
    ts = p[PARAMS.control_period]
    n_sub = int(p[PARAMS.substeps])
    h = ts / n_sub
    t = k * ts
    head_now = s[STATE.head_position]
    position = s[POSITION]
    velocity = s[VELOCITY]
    cutter.cutter_step(p, s, cutter_target, PARAMS.cutter, STATE.cutter)
    stalled = faults.stage_stalled(p, k, PARAMS.faults) if with_faults else False
    loads = STATE.contact + contact.STATE.loads
    ends = STATE.contact + contact.STATE.ends
    for j in range(n_sub):
        indentation_start = position - head_now
        if stalled:
            velocity = 0.0
        else:
            position, velocity = stage.stage_substep(p, position, velocity, command, PARAMS.stage)
        t_sub = t + (j + 1) * h
        head_now = head.head_advance(p, samples, t_sub, s, PARAMS.head, STATE.head)
        if with_faults:
            head_now += faults.head_offset(p, t_sub, PARAMS.faults)
        s[loads + j] = 0.5 * (indentation_start + position - head_now)
        s[ends + j] = position - head_now  # where a free membrane's surface is met
    contact.contact_period(p, s, PARAMS.contact, STATE.contact)
    s[POSITION] = position
    s[VELOCITY] = velocity
    s[STATE.head_position] = head_now
    return head_now


@compiled_loop
def plant_period(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    samples: NDArray[np.float64],
    key: np.uint64,
    k: int,
    command: float,
    cutter_target: float,
) -> None:
    """One real-time period of a simulated device, with its faults: advance period ``k - 1``
    with the command, then sense at ``k`` (call with ``k = 0`` to start).

    Parameters
    ----------
    p, s, samples
        The plant's vectors (:class:`PlantArrays`); the sensed sample is left in the first
        fields of ``s``.
    key
        The noise stream's key.
    k
        The control step to sense at.
    command, cutter_target
        The stage command (V) and the CR mechanism's target (mm) over period ``k - 1``.
    """
    if k > 0:
        plant_advance(p, s, samples, command, cutter_target, k - 1, True)
    plant_sense(p, s, samples, key, k, True)
