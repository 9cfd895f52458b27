"""The contact-aware feed-forward of our modes, sample by sample against hand-computed values:
the seek while contact is lost, the bumpless regain, the fade-in after the touch and the
indentation floor. The paper's modes do none of it."""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.config import Config, with_overrides
from headmotion.control.cascade import (
    STATE,
    Cascade,
    Mode,
    cascade_step,
    engage_force_control,
)

TOUCH_MM, FORCE_N = 0.3, 0.04


def cascade(config: Config, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
    block = Cascade.from_config(config, mode)
    # the stage at rest in equilibrium contact: d = x - F/k, so the estimate starts there
    return block.params(), block.initial_state(mode, TOUCH_MM, FORCE_N)


def test_seek_advances_the_held_estimate_at_the_seek_speed(paper_config: Config) -> None:
    p, s = cascade(paper_config, Mode.FORCE_DOB3_LEAD)
    held = s[STATE.held_estimate]
    speed = paper_config.compensators.seek_speed_mm_s
    ts = paper_config.simulation.control_period_s
    for k in range(1, 201):  # no force: contact is lost
        cascade_step(p, s, TOUCH_MM, 0.0, int(Mode.FORCE_DOB3_LEAD))
        assert s[STATE.contact_lost] == 1.0
        assert s[STATE.held_estimate] == pytest.approx(held + k * speed * ts, rel=1e-12)


def test_the_papers_dob_follows_its_estimate_without_a_seek(paper_config: Config) -> None:
    p, s = cascade(paper_config, Mode.FORCE_DOB)
    for _ in range(200):
        cascade_step(p, s, TOUCH_MM, 0.0, int(Mode.FORCE_DOB))
        assert s[STATE.contact_lost] == 0.0
        assert s[STATE.held_estimate] == s[STATE.disturbance_estimate]


def test_regain_is_bumpless_in_the_position_reference(paper_config: Config) -> None:
    """At the sample the force returns, the force integral takes the step between the held
    and the live estimate: x_ref moves by what the PIDF's P and D terms do, not by that step."""
    config = with_overrides(paper_config, {"compensators": {"indentation_floor_mm": 0.0}})
    p, s = cascade(config, Mode.FORCE_DOB3_LEAD)
    mode = int(Mode.FORCE_DOB3_LEAD)
    for _ in range(300):  # lost for 0.3 s: the held estimate moves 0.6 mm ahead
        cascade_step(p, s, TOUCH_MM, 0.0, mode)
    before = s[STATE.position_reference]
    held = s[STATE.feedforward_output]
    cascade_step(p, s, TOUCH_MM, FORCE_N, mode)  # the force is back, at the set point
    live = s[STATE.feedforward_output]
    assert abs(live - held) > 0.3  # a real step between the two estimates...
    assert abs(s[STATE.position_reference] - before) < 0.05  # ...that x_ref does not take


def test_touch_fades_the_feed_forward_in_over_engage_s(paper_config: Config) -> None:
    p, s = cascade(paper_config, Mode.FORCE_DOB3_LEAD)
    mode = int(Mode.FORCE_DOB3_LEAD)
    engage_force_control(p, s, FORCE_N, mode)
    assert s[STATE.blend] == 0.0
    assert s[STATE.engaged_feedforward] == s[STATE.feedforward_output]
    steps = round(paper_config.compensators.engage_s / paper_config.simulation.control_period_s)
    for k in range(1, steps + 1):
        cascade_step(p, s, TOUCH_MM, FORCE_N, mode)
        assert s[STATE.blend] == pytest.approx(min(1.0, k / steps), abs=1e-9)
    # the paper's DOB engages at once
    p, s = cascade(paper_config, Mode.FORCE_DOB)
    s[STATE.blend] = 1.0
    engage_force_control(p, s, FORCE_N, int(Mode.FORCE_DOB))
    assert s[STATE.blend] == 1.0


def membrane_estimate(s: np.ndarray) -> float:
    return s[STATE.reference_offset] + s[STATE.feedforward_output] + s[STATE.learned_output]


def test_the_floor_keeps_x_ref_past_the_estimated_membrane(paper_config: Config) -> None:
    """A force far above the set point asks the PIDF to withdraw; the reference stops at the
    estimated membrane plus the floor, and the integral does not wind up beyond it."""
    floor = paper_config.compensators.indentation_floor_mm
    assert floor > 0.0
    p, s = cascade(paper_config, Mode.FORCE_DOB3_LEAD)
    mode = int(Mode.FORCE_DOB3_LEAD)
    for _ in range(500):
        cascade_step(p, s, TOUCH_MM, 0.3, mode)  # 0.26 N too much, for 0.5 s
        assert s[STATE.position_reference] >= membrane_estimate(s) + floor - 1e-12
    assert s[STATE.position_reference] == pytest.approx(membrane_estimate(s) + floor, abs=1e-12)
    # without the floor the same force withdraws the reference past the membrane
    config = with_overrides(paper_config, {"compensators": {"indentation_floor_mm": 0.0}})
    p0, s0 = cascade(config, Mode.FORCE_DOB3_LEAD)
    for _ in range(500):
        cascade_step(p0, s0, TOUCH_MM, 0.3, mode)
    assert s0[STATE.position_reference] < membrane_estimate(s0) - 0.1
    # and the anti-windup held the integral there: as soon as the force is below the set
    # point the reference moves off the floor toward the membrane (a wound-up integral would
    # hold it down for as long as it took to unwind)
    cascade_step(p, s, TOUCH_MM, 0.02, mode)
    assert s[STATE.position_reference] > membrane_estimate(s) + floor + 1e-3


def test_the_floor_waits_engage_s_after_a_regain(paper_config: Config) -> None:
    p, s = cascade(paper_config, Mode.FORCE_DOB3_LEAD)
    mode = int(Mode.FORCE_DOB3_LEAD)
    floor = paper_config.compensators.indentation_floor_mm
    for _ in range(50):  # contact lost for 50 ms
        cascade_step(p, s, TOUCH_MM, 0.0, mode)
    steps = round(paper_config.compensators.engage_s / paper_config.simulation.control_period_s)
    below = 0
    for k in range(steps + 300):  # back, with a force that asks for a withdrawal
        cascade_step(p, s, TOUCH_MM, 0.3, mode)
        if k < steps - 1:  # the regain's sample sets it to 0, each later one adds 1/steps
            assert s[STATE.since_regain] == pytest.approx(k / steps, abs=1e-9)
            below += s[STATE.position_reference] < membrane_estimate(s) + floor - 1e-9
        elif k > steps:
            assert s[STATE.since_regain] == 1.0
            assert s[STATE.position_reference] >= membrane_estimate(s) + floor - 1e-12
    assert below > 0  # the floor was off while the estimate settled
    # the paper's DOB never sets a floor
    p, s = cascade(paper_config, Mode.FORCE_DOB)
    for _ in range(500):
        cascade_step(p, s, TOUCH_MM, 0.3, int(Mode.FORCE_DOB))
    assert s[STATE.position_reference] < membrane_estimate(s) - 0.1
