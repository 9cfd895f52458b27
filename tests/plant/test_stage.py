"""The USM stage against its transfer function and closed-form friction results."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from headmotion.plant.stage import StageModel, stage_substep

H = 1e-4


def run(model: StageModel, commands: np.ndarray, position: float = 0.0) -> np.ndarray:
    p = model.params()
    x, v = position, 0.0
    out = np.empty(len(commands))
    for i, u in enumerate(commands):
        out[i] = x
        x, v = stage_substep(p, x, v, float(u))
    return out


def settle(
    model: StageModel, command: float, steps: int, x: float = 0.0, v: float = 0.0
) -> tuple[float, float]:
    p = model.params()
    for _ in range(steps):
        x, v = stage_substep(p, x, v, command)
    return x, v


@pytest.mark.parametrize("viscous", [0.0, 0.05])
def test_linear_stage_matches_zoh_transfer_function(viscous: float) -> None:
    model = StageModel(gain=2000.0, pole=500.0, substep_s=H, viscous=viscous)
    commands = 0.3 * np.sin(2 * np.pi * 7.0 * np.arange(3000) * H) + 0.1
    pole = 500.0 + 2000.0 * viscous
    reference = ct.forced_response(
        ct.sample_system(ct.tf([2000.0], [1.0, pole, 0.0]), H, method="zoh"), inputs=commands
    )
    np.testing.assert_allclose(run(model, commands), reference.outputs, rtol=1e-9, atol=1e-12)


def test_double_integrator_when_pole_is_zero() -> None:
    model = StageModel(gain=2.0, pole=0.0, substep_s=H)
    x = run(model, np.ones(1001))
    assert x[-1] == pytest.approx(0.5 * 2.0 * (1000 * H) ** 2, rel=1e-12)


FRICTION = dict(
    gain=2000.0,
    pole=500.0,
    substep_s=H,
    coulomb_forward=0.4,
    coulomb_backward=0.5,
    static_forward=0.48,
    static_backward=0.6,
    stribeck_velocity=0.05,
)


@pytest.mark.parametrize("command", [0.47, -0.59, 0.0, 0.2])
def test_stiction_holds_inside_breakaway_band(command: float) -> None:
    x = run(StageModel(**FRICTION), np.full(5000, command), position=1.0)
    assert np.all(x == 1.0)


@pytest.mark.parametrize(("command", "coulomb"), [(1.5, 0.4), (-1.5, -0.5)])
def test_sliding_velocity_is_closed_form(command: float, coulomb: float) -> None:
    _, v = settle(StageModel(**FRICTION), command, 20000)  # 2 s, far beyond the 2 ms lag
    # v' = -a v + b (u - f_c) = 0 at steady state (Stribeck term has decayed)
    assert v == pytest.approx(2000.0 * (command - coulomb) / 500.0, rel=1e-9)


def test_velocity_reversal_sticks_the_stage() -> None:
    model = StageModel(**FRICTION)
    x, v = settle(model, 1.0, 1000)
    assert v > 0.0
    _, v = settle(model, 0.0, 2000, x, v)  # friction alone decelerates it to rest
    assert v == 0.0


def test_command_saturation_and_travel_limits() -> None:
    limited = StageModel(gain=2000.0, pole=500.0, substep_s=H, command_limit=2.0, travel_max=0.5)
    free = StageModel(gain=2000.0, pole=500.0, substep_s=H)
    commands = np.full(200, 50.0)
    np.testing.assert_allclose(run(limited, commands)[:100], run(free, np.full(200, 2.0))[:100])
    x = run(limited, np.full(20000, 50.0))
    assert x.max() == 0.5
    assert math.isclose(x[-1], 0.5)
