"""The composite motion controller: its linear part against the discrete PID transfer function,
and the closed inner loop against G_m(s)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.config import with_overrides
from headmotion.control.motion import MotionController, motion_step
from headmotion.plant.stage import StageModel, stage_substep

TS = 0.001


def test_linear_part_is_tustin_integral_and_backward_difference(ideal_config) -> None:
    controller = MotionController.from_config(ideal_config)
    g = controller.gains
    z = ct.tf([1.0, 0.0], [1.0], TS)
    reference_pid = g.kp + g.ki * TS / 2 * (z + 1) / (z - 1) + g.kd * (z - 1) / (TS * z)
    errors = np.random.default_rng(1).standard_normal(2000) * 1e-3
    p = controller.params()
    state = controller.initial_state(0.0)
    ours = np.array([motion_step(p, state, float(e), 0.0) for e in errors])
    expected = ct.forced_response(reference_pid, inputs=errors).outputs
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("frequency_hz", [0.2, 5.0, 20.0])
def test_closed_inner_loop_tracks_like_gm(ideal_config, frequency_hz: float) -> None:
    controller = MotionController.from_config(ideal_config)
    stage = StageModel.from_config(ideal_config)
    n_sub = ideal_config.simulation.plant_substeps
    p, sp = controller.params(), stage.params()
    state = controller.initial_state(0.0)
    position, velocity = 0.0, 0.0
    w = 2 * np.pi * frequency_hz
    n = round(6 / frequency_hz / TS)
    t = np.arange(n) * TS
    reference = 0.1 * np.sin(w * t)
    x = np.empty(n)
    for k in range(n):
        x[k] = position
        u = motion_step(p, state, reference[k], position)
        for _ in range(n_sub):
            position, velocity = stage_substep(sp, position, velocity, u)
    last = t >= 3 / frequency_hz
    basis = np.column_stack([np.sin(w * t[last]), np.cos(w * t[last]), np.ones(last.sum())])
    (a, b, _), *_ = np.linalg.lstsq(basis, x[last], rcond=None)
    s = ct.tf("s")
    gm = ct.feedback(
        (controller.gains.kp + controller.gains.ki / s + controller.gains.kd * s)
        * ct.tf([2000.0], [1.0, 500.0, 0.0]),
        1,
    )
    expected = gm(1j * w) * 0.1
    # sampling adds about half a period of delay in the loop: a few per cent at 20 Hz
    tolerance = 1e-3 if frequency_hz < 1 else 0.06
    assert abs(complex(a, b)) == pytest.approx(abs(expected), rel=tolerance)


def test_command_is_limited_with_antiwindup(paper_config) -> None:
    config = with_overrides(paper_config, {"stage": {"command_limit_v": 1.0}})
    controller = MotionController.from_config(config)
    p = controller.params()
    state = controller.initial_state(0.0)
    commands = [motion_step(p, state, 5.0, 0.0) for _ in range(2000)]
    assert max(commands) == 1.0
    integral_when_saturated = state[0]
    commands = [motion_step(p, state, 5.0, 0.0) for _ in range(2000)]
    assert state[0] == integral_when_saturated


def test_friction_compensation_follows_velocity_sign(paper_config) -> None:
    config = with_overrides(paper_config, {"motion_controller": {"sliding_mode": False}})
    controller = MotionController.from_config(config)
    p = controller.params()
    forward = controller.initial_state(0.0)
    backward = controller.initial_state(0.0)
    for k in range(1, 200):  # the stage moving at +-1 mm/s, reference following exactly
        up = motion_step(p, forward, k * TS, k * TS)
        down = motion_step(p, backward, -k * TS, -k * TS)
    assert up == pytest.approx(0.45 - 0.05, rel=1e-6)
    assert down == pytest.approx(-0.45 - 0.05, rel=1e-6)
