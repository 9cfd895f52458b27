"""The one plant step: the real-time path (plant_period) is the procedure kernel's plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.layout import span
from headmotion.plant import head
from headmotion.plant.faults import Fault
from headmotion.plant.head import parse_head_motion, sine
from headmotion.plant.noise import stream_key
from headmotion.sim import plant
from headmotion.sim.plant import PlantParams, build_plant, plant_period
from headmotion.sim.procedure import simulate_procedure


@pytest.fixture(scope="module")
def config():
    return load_config()


def test_plant_period_replays_the_procedure_kernel(config) -> None:
    """Driven with the kernel's commands and cutter motion, period by period, the plant of the
    simulated devices senses what the kernel's plant sensed, bit for bit (faults included)."""
    motion = parse_head_motion(config.procedure.head_motion)
    faults = [Fault("spike", 3.0, 0.2), Fault("encoder-jump", 9.0, 0.03)]
    result = simulate_procedure(config, Mode.FORCE_DOB, motion, faults, record=True)
    n = len(result.timeseries)
    command = result.column("u_v")
    cutter = result.column("cutter_mm")
    head0 = float(motion.position(np.zeros(1))[0])
    rig = build_plant(config, motion, head0 - config.procedure.initial_gap_mm, 0.0, faults)
    key = stream_key(config.simulation.seed)
    s = rig.state
    sensed = np.zeros((n, 5))
    for k in range(n):
        # the cutter steps toward its target at a bounded speed: its next position is a target
        # it reaches exactly
        target = cutter[k] if k > 0 else 0.0
        plant_period(rig.params, s, rig.head_samples, key, k, command[k - 1], target)
        reading = s[plant.STATE.force_reading] if s[plant.STATE.force_valid] else math.nan
        sensed[k] = (
            s[plant.POSITION],
            s[plant.STATE.head_position],
            s[plant.STATE.true_force],
            reading,
            s[plant.STATE.encoder_reading],
        )
    expected = np.column_stack(
        [result.column(c) for c in ("x_mm", "d_mm", "force_true_n", "force_measured_n")]
        + [result.column("encoder_mm")]
    )
    np.testing.assert_array_equal(sensed, expected)
    assert np.isnan(sensed[:, 3]).sum() == 0  # neither fault drops a reading


def test_the_plant_stores_the_head_s_sub_step_rotations(config) -> None:
    motion = sine(0.2, 1.0, 0.3)
    rig = build_plant(config, motion, 0.0, 0.0)
    program = rig.params[span(PlantParams, "head")]
    h = config.simulation.control_period_s / config.simulation.plant_substeps
    omega = 2.0 * math.pi * 0.2
    rotation = program[head.PARAMS.rotation : head.PARAMS.rotation + 2]
    np.testing.assert_allclose(rotation, [math.sin(omega * h), math.cos(omega * h)], rtol=1e-15)
    assert rig.params[plant.PARAMS.control_period] == config.simulation.control_period_s
    assert rig.state[plant.POSITION] == 0.0 and rig.state[plant.VELOCITY] == 0.0
    assert rig.state[plant.CUTTER] == config.cutter.in_tube_mm
