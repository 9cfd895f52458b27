"""The compiled closed-loop kernel: plant, sensors and the cascade, sample by sample.

Per control period ``[t_k, t_k+1)``:

1. the sensors read the stage position and the contact force at ``t_k``;
2. :func:`~headmotion.control.cascade.cascade_step` computes the command ``u_k``;
3. the plant is integrated over the period in ``plant_substeps`` fixed sub-steps with ``u_k``
   held: the stage sub-step by sub-step (friction switches), the membrane in one fused update
   from each sub-step's load, the mean of the indentation at its start and end (second-order
   accurate for a smoothly varying indentation).

Metrics are accumulated over the steady-state window ``k >= window_start`` and time series are
written to a caller-provided array; the loop allocates nothing, and the per-sample blocks are
inlined into it (``inline="always"``), so it carries no call or array-view overhead.
:func:`run_batch` runs many scenarios in parallel with ``numba.prange``; each scenario's noise
is a pure function of its seed and sample index, so results do not depend on threads or
chunking.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.control import cascade
from headmotion.plant import contact, sensors, stage
from headmotion.plant.head import PHASORS, head_advance, head_rotation, head_start
from headmotion.plant.noise import keyed_normal_pair, keyed_standard_normal, stream_key

HEAD_RESYNC_STEPS = 1000
"""Head-motion phasors are recomputed exactly this often (control steps); in between they
rotate, drifting by about 1e-13 over that span."""

# plant parameter layout
CONTROL_PERIOD = 0
SUBSTEPS = 1
STAGE = 2
CONTACT = STAGE + stage.N_PARAMS
FORCE_SENSOR = CONTACT + contact.N_PARAMS
ENCODER = FORCE_SENSOR + sensors.N_PARAMS
N_PLANT_PARAMS = ENCODER + sensors.N_PARAMS

# plant state layout
STAGE_STATE = 0
CONTACT_STATE = STAGE_STATE + stage.N_STATE
N_PLANT_STATE = CONTACT_STATE + contact.N_STATE

# metrics layout (sums and maxima over the window)
FORCE_ERROR_SQ = 0
FORCE_ERROR_MAX = 1
TRUE_FORCE_ERROR_SQ = 2
TRUE_FORCE_ERROR_MAX = 3
ESTIMATE_ERROR_SQ = 4
ESTIMATE_ERROR_MAX = 5
CONTACT_LOST_STEPS = 6
WINDOW_STEPS = 7
FORCE_ERROR_SUM = 8
N_METRICS = 9

# record layout (one row per recorded control step)
REC_TIME = 0
REC_POSITION = 1
REC_HEAD = 2
REC_FORCE_MEASURED = 3
REC_FORCE_TRUE = 4
REC_FORCE_REFERENCE = 5
REC_ESTIMATE = 6
REC_COMMAND = 7
REC_CONTACT = 8
REC_POSITION_REFERENCE = 9
N_RECORD = 10
RECORD_COLUMNS = (
    "t_s",
    "x_mm",
    "d_mm",
    "force_measured_n",
    "force_true_n",
    "force_reference_n",
    "d_hat_mm",
    "u_v",
    "contact",
    "x_ref_mm",
)


@compiled_loop
def run_scenario(
    control_p: NDArray[np.float64],
    control_s: NDArray[np.float64],
    plant_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    mode: int,
    n_steps: int,
    seed: int,
    window_start: int,
    metrics: NDArray[np.float64],
    record: NDArray[np.float64],
    record_every: int,
) -> None:
    """Run one closed-loop scenario for ``n_steps`` control periods, in place.

    ``control_s`` and ``plant_s`` hold the initial state and are left at the final state.
    ``metrics`` (length :data:`N_METRICS`) receives the window sums; ``record`` (rows of
    :data:`N_RECORD`, possibly zero rows) receives every ``record_every``-th step.
    """
    ts = plant_p[CONTROL_PERIOD]
    n_sub = int(plant_p[SUBSTEPS])
    h = ts / n_sub
    stage_p = plant_p[STAGE:CONTACT]
    contact_p = plant_p[CONTACT:FORCE_SENSOR]
    force_sensor_p = plant_p[FORCE_SENSOR:ENCODER]
    encoder_p = plant_p[ENCODER:N_PLANT_PARAMS]
    contact_s = plant_s[CONTACT_STATE:N_PLANT_STATE]
    force_reference = control_p[cascade.PARAMS.desired_force]
    one_sided = contact_p[contact.ONE_SIDED] != 0.0
    noisy_force = force_sensor_p[sensors.NOISE_STD] != 0.0
    noisy_position = encoder_p[sensors.NOISE_STD] != 0.0
    noise_force = noise_position = 0.0
    key = stream_key(seed)
    n_record = record.shape[0]
    # per-scenario scratch, allocated once, outside the control loop
    phasor = np.empty(PHASORS)
    rotation = np.empty(PHASORS)
    loads = np.empty(n_sub)
    head_rotation(head_p, h, rotation)

    # the stage state and the window sums live in registers during the loop
    position = plant_s[STAGE_STATE + stage.X]
    velocity = plant_s[STAGE_STATE + stage.V]
    force_sq = force_max = force_sum = 0.0
    true_sq = true_max = estimate_sq = estimate_max = 0.0
    lost_steps = 0
    head = 0.0
    for k in range(n_steps):
        t = k * ts
        if k % HEAD_RESYNC_STEPS == 0:  # otherwise the last sub-step's rotation is at t
            head = head_start(head_p, head_samples, t, phasor)
        true_force = contact.contact_force(contact_p, contact_s, position - head)
        if noisy_position:
            noise_force, noise_position = keyed_normal_pair(key, k)
        elif noisy_force:  # the same force draw, without the unused second one
            noise_force = keyed_standard_normal(key, k)
        measured_force = sensors.sensor_reading(force_sensor_p, true_force, noise_force)
        measured_position = sensors.sensor_reading(encoder_p, position, noise_position)
        command = cascade.cascade_step(
            control_p, control_s, measured_position, measured_force, mode
        )
        estimate = control_s[cascade.STATE.disturbance_estimate]
        in_contact = true_force > 0.0 or not one_sided

        if k >= window_start:
            force_error = measured_force - force_reference
            true_error = true_force - force_reference
            estimate_error = estimate - head
            force_sum += force_error
            force_sq += force_error * force_error
            force_max = max(force_max, abs(force_error))
            true_sq += true_error * true_error
            true_max = max(true_max, abs(true_error))
            estimate_sq += estimate_error * estimate_error
            estimate_max = max(estimate_max, abs(estimate_error))
            if not in_contact:
                lost_steps += 1

        if n_record > 0 and k % record_every == 0:
            row = k // record_every
            if row < n_record:
                record[row, REC_TIME] = t
                record[row, REC_POSITION] = position
                record[row, REC_HEAD] = head
                record[row, REC_FORCE_MEASURED] = measured_force
                record[row, REC_FORCE_TRUE] = true_force
                record[row, REC_FORCE_REFERENCE] = force_reference
                record[row, REC_ESTIMATE] = estimate
                record[row, REC_COMMAND] = command
                record[row, REC_CONTACT] = 1.0 if in_contact else 0.0
                record[row, REC_POSITION_REFERENCE] = control_s[cascade.STATE.position_reference]

        # the stage needs every sub-step (friction); the membrane, linear in its load, takes
        # the period's sub-step loads in one fused update
        for j in range(n_sub):
            indentation_start = position - head
            position, velocity = stage.stage_substep(stage_p, position, velocity, command)
            head = head_advance(head_p, head_samples, t + (j + 1) * h, phasor, rotation)
            loads[j] = contact.membrane_load(contact_p, 0.5 * (indentation_start + position - head))
        contact.contact_period(contact_p, contact_s, loads)

    plant_s[STAGE_STATE + stage.X] = position
    plant_s[STAGE_STATE + stage.V] = velocity
    metrics[FORCE_ERROR_SQ] = force_sq
    metrics[FORCE_ERROR_MAX] = force_max
    metrics[FORCE_ERROR_SUM] = force_sum
    metrics[TRUE_FORCE_ERROR_SQ] = true_sq
    metrics[TRUE_FORCE_ERROR_MAX] = true_max
    metrics[ESTIMATE_ERROR_SQ] = estimate_sq
    metrics[ESTIMATE_ERROR_MAX] = estimate_max
    metrics[CONTACT_LOST_STEPS] = lost_steps
    metrics[WINDOW_STEPS] = max(n_steps - window_start, 0)


@njit(cache=True, parallel=True)
def run_batch(
    control_p: NDArray[np.float64],
    control_s: NDArray[np.float64],
    plant_p: NDArray[np.float64],
    plant_s: NDArray[np.float64],
    head_p: NDArray[np.float64],
    head_samples: NDArray[np.float64],
    modes: NDArray[np.int64],
    n_steps: int,
    seeds: NDArray[np.int64],
    window_start: int,
    metrics: NDArray[np.float64],
) -> None:
    """Run many scenarios (one per row of the 2-D arrays) in parallel, metrics only.

    ``head_samples`` is 2-D with one row per scenario (pad sine programs with a single zero).
    """
    empty = np.zeros((0, N_RECORD))
    for i in prange(control_p.shape[0]):
        run_scenario(
            control_p[i],
            control_s[i],
            plant_p[i],
            plant_s[i],
            head_p[i],
            head_samples[i],
            modes[i],
            n_steps,
            seeds[i],
            window_start,
            metrics[i],
            empty,
            1,
        )
