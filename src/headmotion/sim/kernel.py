"""The compiled closed-loop kernel: the plant and the cascade, sample by sample.

Per control period ``[t_k, t_k+1)``:

1. the sensors read the stage position and the contact force at ``t_k``
   (:func:`~headmotion.sim.plant.plant_sense`);
2. :func:`~headmotion.control.cascade.cascade_step` computes the command ``u_k``;
3. the plant is integrated over the period with ``u_k`` held
   (:func:`~headmotion.sim.plant.plant_advance`).

The plant is the one :mod:`headmotion.sim.plant` defines, with its device-side faults off at
compile time (a scenario has none). Metrics are accumulated over the steady-state window
``k >= window_start`` and time series are written to a caller-provided array; the loop
allocates nothing, and the per-sample blocks are inlined into it (``inline="always"``), so it
carries no call or array-view overhead. :func:`run_batch` runs many scenarios in parallel with
``numba.prange``; each scenario's noise is a pure function of its seed and sample index, so
results do not depend on threads or chunking.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from headmotion.compiled import compiled_loop
from headmotion.control import cascade
from headmotion.layout import field_names, packed
from headmotion.plant import contact
from headmotion.plant.noise import stream_key
from headmotion.sim import plant
from headmotion.sim.plant import plant_advance, plant_sense


class MetricSums(NamedTuple):
    """Layout of the kernel's window sums and maxima: field sizes."""

    force_error_sq: int = 1
    force_error_max: int = 1
    true_force_error_sq: int = 1
    true_force_error_max: int = 1
    estimate_error_sq: int = 1
    estimate_error_max: int = 1
    contact_lost_steps: int = 1
    window_steps: int = 1
    force_error_sum: int = 1


class Record(NamedTuple):
    """One recorded control step: field sizes (all 1); the names are the columns."""

    t_s: int = 1
    x_mm: int = 1
    d_mm: int = 1
    force_measured_n: int = 1
    force_true_n: int = 1
    force_reference_n: int = 1
    d_hat_mm: int = 1
    u_v: int = 1
    contact: int = 1
    x_ref_mm: int = 1


METRIC, N_METRICS = packed(MetricSums)
RECORD, N_RECORD = packed(Record)
RECORD_COLUMNS = field_names(Record)


class ScenarioArrays(NamedTuple):
    """The kernel's bundle for one scenario (or, stacked by
    :func:`~headmotion.layout.stack_batch`, for a batch): the cascade's and the plant's
    vectors, the head motion's samples, the mode and the noise seed."""

    control_p: NDArray[np.float64]
    control_s: NDArray[np.float64]
    plant_p: NDArray[np.float64]
    plant_s: NDArray[np.float64]
    head_samples: NDArray[np.float64]
    mode: int
    seed: int


@compiled_loop
def run_scenario(
    scenario: ScenarioArrays,
    n_steps: int,
    window_start: int,
    metrics: NDArray[np.float64],
    record: NDArray[np.float64],
    record_every: int,
) -> None:
    """Run one closed-loop scenario for ``n_steps`` control periods, in place.

    Parameters
    ----------
    scenario
        The bundle; its states hold the initial state and are left at the final one.
    n_steps
        Control periods to run.
    window_start
        The first step of the metrics window.
    metrics
        Receives the window sums (:class:`MetricSums`).
    record
        Receives every ``record_every``-th step (rows of :class:`Record`, possibly none).
    record_every
        The recording's decimation.
    """
    control_p = scenario.control_p
    control_s = scenario.control_s
    plant_p = scenario.plant_p
    plant_s = scenario.plant_s
    head_samples = scenario.head_samples
    mode = scenario.mode
    key = stream_key(scenario.seed)
    ts = plant_p[plant.PARAMS.control_period]
    force_reference = control_p[cascade.PARAMS.desired_force]
    one_sided = plant_p[plant.PARAMS.contact + contact.PARAMS.one_sided] != 0.0
    n_record = record.shape[0]
    # the window sums live in registers during the loop
    force_sq = force_max = force_sum = 0.0
    true_sq = true_max = estimate_sq = estimate_max = 0.0
    lost_steps = 0
    for k in range(n_steps):
        position = plant_s[plant.POSITION]
        head, true_force, measured_force, _, measured_position = plant_sense(
            plant_p, plant_s, head_samples, key, k, False
        )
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
                record[row, RECORD.t_s] = k * ts
                record[row, RECORD.x_mm] = position
                record[row, RECORD.d_mm] = head
                record[row, RECORD.force_measured_n] = measured_force
                record[row, RECORD.force_true_n] = true_force
                record[row, RECORD.force_reference_n] = force_reference
                record[row, RECORD.d_hat_mm] = estimate
                record[row, RECORD.u_v] = command
                record[row, RECORD.contact] = 1.0 if in_contact else 0.0
                record[row, RECORD.x_ref_mm] = control_s[cascade.STATE.position_reference]

        # the scenario's CR mechanism stays where it is
        cutter_position = plant_s[plant.CUTTER]
        plant_advance(plant_p, plant_s, head_samples, command, cutter_position, k, False)

    metrics[METRIC.force_error_sq] = force_sq
    metrics[METRIC.force_error_max] = force_max
    metrics[METRIC.force_error_sum] = force_sum
    metrics[METRIC.true_force_error_sq] = true_sq
    metrics[METRIC.true_force_error_max] = true_max
    metrics[METRIC.estimate_error_sq] = estimate_sq
    metrics[METRIC.estimate_error_max] = estimate_max
    metrics[METRIC.contact_lost_steps] = lost_steps
    metrics[METRIC.window_steps] = max(n_steps - window_start, 0)


@njit(cache=True, parallel=True)
def run_batch(
    batch: ScenarioArrays, n_steps: int, window_start: int, metrics: NDArray[np.float64]
) -> None:
    """Run many scenarios in parallel, metrics only.

    Parameters
    ----------
    batch
        The scenarios' bundles stacked (:func:`~headmotion.layout.stack_batch`): one row
        each, recorded head motions zero-padded.
    n_steps, window_start
        As for :func:`run_scenario`, the same for every scenario.
    metrics
        Receives one row of window sums per scenario.
    """
    empty = np.zeros((0, N_RECORD))
    for i in prange(batch.control_p.shape[0]):
        scenario = ScenarioArrays(
            batch.control_p[i],
            batch.control_s[i],
            batch.plant_p[i],
            batch.plant_s[i],
            batch.head_samples[i],
            batch.mode[i],  # type: ignore[index]  # stacked: one int per scenario
            batch.seed[i],  # type: ignore[index]
        )
        run_scenario(scenario, n_steps, window_start, metrics[i], empty, 1)
