"""The CR mechanism: a rate-limited move to its target within its travel."""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.plant.cutter import CutterModel, cutter_step


def test_moves_at_its_speed_and_stops_at_the_target() -> None:
    config = load_config()
    p = CutterModel.from_config(config).params()
    state = np.array([config.cutter.in_tube_mm])
    # -0.3 mm to +1.0 mm at 5 mm/s: 0.005 mm per 1 ms period, 260 periods
    path = [cutter_step(p, state, config.cutter.out_mm) for _ in range(300)]
    assert path[0] == pytest.approx(-0.295)
    assert path[99] == pytest.approx(-0.3 + 0.5)
    assert path[259] == pytest.approx(1.0) and path[299] == 1.0


def test_targets_beyond_the_travel_are_clamped() -> None:
    config = load_config()
    p = CutterModel.from_config(config).params()
    state = np.array([0.0])
    for _ in range(2000):
        position = cutter_step(p, state, -50.0)
    assert position == config.cutter.home_mm
