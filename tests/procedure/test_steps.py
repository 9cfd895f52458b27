"""The five-step state machine against hand-computed sequences of readings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import load_config, with_overrides
from headmotion.control.cascade import Mode
from headmotion.procedure import steps
from headmotion.procedure.steps import PARAMS, STATE, Procedure

S = STATE
TS = 0.001


@pytest.fixture()
def config():
    return load_config(preset="paper")


def machine(config, position=-1.5):
    procedure = Procedure(config, int(Mode.FORCE_DOB))
    return procedure.params(), procedure.initial_state(position)


def step(p, s, position=-1.5, force=0.0, cutter=-0.3, pause=False):
    s[S.position], s[S.force], s[S.cutter], s[S.pause] = position, force, cutter, float(pause)
    steps.procedure_step(p, s)
    return steps.STATE_NAMES[int(s[S.step])]


def run_until(p, s, state, limit=100_000, **readings):
    for n in range(1, limit + 1):
        if step(p, s, **readings) == state:
            return n
    raise AssertionError(f"never reached {state}; at {steps.STATE_NAMES[int(s[S.step])]}")


def test_params_are_in_samples_and_mm_per_sample(config) -> None:
    p, _ = machine(config)
    assert p[PARAMS.self_test] == 200  # 0.2 s at 1 kHz
    assert p[PARAMS.approach_step] == pytest.approx(0.001)  # 1 mm/s
    assert p[PARAMS.stiffness] == pytest.approx(35.87 / 19.0)
    assert p[PARAMS.mode] == int(Mode.FORCE_DOB)


def test_start_standoff_and_self_test(config) -> None:
    p, s = machine(config)
    assert step(p, s) == "STANDOFF"  # auto start on the first sample
    assert s[S.standoff] == -1.5
    assert run_until(p, s, "SELF_TEST_FORCE") == 200  # standoff_settle_s = 0.2 s
    rng = np.random.default_rng(3)
    readings = 0.004 + 0.001 * rng.standard_normal(200)
    for value in readings[:-1]:
        assert step(p, s, force=value) == "SELF_TEST_FORCE"
    assert step(p, s, force=readings[-1]) == "SELF_TEST_ENCODER"
    assert s[S.self_test_done] == 1.0
    assert s[S.force_zero] == pytest.approx(readings.mean(), rel=1e-12)
    assert s[S.noise] == pytest.approx(readings.std(ddof=1), rel=1e-9)


@pytest.mark.parametrize(
    ("offset", "noise", "reason"),
    [(0.03, 0.001, steps.REASON_FORCE_ZERO), (0.0, 0.008, steps.REASON_NOISE)],
)
def test_self_test_failures(config, offset, noise, reason) -> None:
    p, s = machine(config)
    run_until(p, s, "SELF_TEST_FORCE")
    values = offset + noise * np.where(np.arange(200) % 2, 1.0, -1.0)
    for value in values:
        name = step(p, s, force=value)
    assert name == "FAILED" and s[S.reason] == reason


def test_encoder_test_moves_back_and_returns(config) -> None:
    p, s = machine(config)
    run_until(p, s, "SELF_TEST_ENCODER")
    # the reference ramps 0.05 mm back at 1 mm/s: 50 samples, the encoder follows exactly
    references = []
    while steps.STATE_NAMES[int(s[S.step])] == "SELF_TEST_ENCODER":
        step(p, s, position=s[S.reference])
        references.append(s[S.reference])
    assert min(references) == pytest.approx(-1.55)
    assert steps.STATE_NAMES[int(s[S.step])] == "APPROACH"


def test_encoder_that_does_not_follow_fails(config) -> None:
    p, s = machine(config)
    run_until(p, s, "SELF_TEST_ENCODER")
    assert run_until(p, s, "FAILED", position=-1.5) == 1000  # encoder_test_timeout_s = 1 s
    assert s[S.reason] == steps.REASON_ENCODER


def approach(config):
    p, s = machine(config)
    run_until(p, s, "SELF_TEST_ENCODER")
    while steps.STATE_NAMES[int(s[S.step])] == "SELF_TEST_ENCODER":
        step(p, s, position=s[S.reference])
    return p, s


def test_approach_touch_engages_compensation(config) -> None:
    p, s = approach(config)
    start = s[S.reference]
    for k in range(1, 11):
        assert step(p, s, position=s[S.reference], force=0.0) == "APPROACH"
        assert s[S.reference] == pytest.approx(start + 0.001 * k)
    assert s[S.control] == steps.POSITION_CONTROL
    assert step(p, s, force=0.0099) == "APPROACH"
    assert step(p, s, force=0.0101) == "SETTLE"  # above touch_threshold_n = 0.01 N
    assert s[S.control] == steps.COMPENSATION
    assert s[S.setpoint] == config.force_controller.desired_force_n


def test_no_touch_within_the_timeout(config) -> None:
    p, s = approach(config)
    assert run_until(p, s, "FAILED") == 6000
    assert s[S.reason] == steps.REASON_NO_TOUCH


def settle(config):
    p, s = approach(config)
    step(p, s, force=0.03)
    return p, s


def test_dwell_needs_the_band_for_the_whole_dwell(config) -> None:
    p, s = settle(config)
    band = config.procedure.settle_band_n  # 15 mN around 0.04 N
    for _ in range(499):
        assert step(p, s, force=0.04 + 0.9 * band) == "SETTLE"
    assert step(p, s, force=0.04 + 1.1 * band) == "SETTLE"  # out: the count restarts
    for _ in range(499):
        assert step(p, s, force=0.04) == "SETTLE"
    assert step(p, s, force=0.04) == "MYRINGOTOMY"


def test_settle_timeout(config) -> None:
    p, s = settle(config)
    assert run_until(p, s, "FAILED", force=0.1) == 5000
    assert s[S.reason] == steps.REASON_NOT_SETTLED


def test_a_learning_touch_holds_a_light_force_then_ramps_in_a_raised_cosine(config) -> None:
    learning = with_overrides(config, {"procedure": {"touch_learn_s": 2.0, "touch_ramp_s": 1.0}})
    p, s = approach(learning)
    assert step(p, s, force=0.0101) == "SETTLE"
    assert s[S.setpoint] == 0.015  # touch_hold_force_n
    # the hold: 2000 samples at 15 mN, the force error in the band or not, no dwell, no timeout
    for _ in range(2000):
        assert step(p, s, force=0.1) == "SETTLE"
        assert s[S.setpoint] == 0.015
    # the ramp: 15 -> 40 mN as 15 + 25 (1 - cos(pi k / 1000)) / 2 mN, k = 1..1000 its samples
    profile = []
    for _ in range(1000):
        assert step(p, s, force=0.1) == "SETTLE"
        profile.append(s[S.setpoint])
    k = np.arange(1, 1001)
    expected = 0.015 + 0.025 * 0.5 * (1.0 - np.cos(np.pi * k / 1000))
    np.testing.assert_allclose(profile, expected, rtol=0, atol=1e-15)
    assert profile[-1] == 0.04
    # then the dwell of the working force, its 5 s timeout counted from the end of the ramp
    assert run_until(p, s, "FAILED", force=0.1) == 5000
    assert s[S.reason] == steps.REASON_NOT_SETTLED


def test_without_the_learning_hold_the_touch_is_unchanged(config) -> None:
    assert config.procedure.touch_learn_s == 0.0
    p, s = approach(config)
    assert step(p, s, force=0.0101) == "SETTLE" and s[S.setpoint] == 0.04
    assert run_until(p, s, "MYRINGOTOMY", force=0.04) == 500


def myringotomy(config):
    p, s = settle(config)
    run_until(p, s, "MYRINGOTOMY", force=0.04)
    return p, s


def test_myringotomy_moves_the_cutter_out_and_back(config) -> None:
    p, s = myringotomy(config)
    cutter = config.cutter
    step(p, s, force=0.04, cutter=cutter.in_tube_mm)
    assert s[S.cutter_target] == cutter.out_mm
    step(p, s, force=0.04, cutter=cutter.out_mm)  # arrived: the incision dwell starts
    for _ in range(99):
        step(p, s, force=0.04, cutter=cutter.out_mm)
    assert s[S.cutter_target] == cutter.out_mm
    step(p, s, force=0.04, cutter=cutter.out_mm)  # 0.1 s later it goes back
    assert s[S.cutter_target] == cutter.in_tube_mm
    assert step(p, s, force=0.04, cutter=cutter.in_tube_mm) == "INSERTION_DWELL"


def test_cutter_that_does_not_move_fails(config) -> None:
    p, s = myringotomy(config)
    assert run_until(p, s, "FAILED", force=0.04, cutter=config.cutter.in_tube_mm) == 1500
    assert s[S.reason] == steps.REASON_CUTTER


def insertion(config):
    p, s = myringotomy(config)
    cutter = config.cutter
    step(p, s, force=0.04, cutter=cutter.out_mm)
    run_until(p, s, "INSERTION_DWELL", force=0.04, cutter=cutter.in_tube_mm)
    run_until(p, s, "INSERTION", force=0.04, cutter=cutter.in_tube_mm)
    return p, s


def test_insertion_ramps_the_force_reference_with_the_depth(config) -> None:
    p, s = insertion(config)
    stiffness = 35.87 / 19.0
    for k in range(1, 1001):  # 0.1 mm at a mean 0.1 mm/s: 1000 samples, raised cosine
        step(p, s, force=s[S.setpoint], cutter=config.cutter.in_tube_mm)
        assert s[S.offset] == pytest.approx(0.05 * (1 - math.cos(math.pi * k / 1000)))
        assert s[S.setpoint] == pytest.approx(0.04 + stiffness * s[S.offset])
    assert s[S.setpoint] == pytest.approx(0.04 + stiffness * 0.1)
    follow_setpoint_until(p, s, "RELEASE", config.cutter.in_tube_mm)
    assert s[S.cutter_target] == config.cutter.home_mm


def follow_setpoint_until(p, s, state, cutter):
    while steps.STATE_NAMES[int(s[S.step])] != state:
        step(p, s, force=s[S.setpoint], cutter=cutter)


def test_release_then_withdraw_to_the_standoff(config) -> None:
    p, s = insertion(config)
    follow_setpoint_until(p, s, "RELEASE", config.cutter.in_tube_mm)
    assert step(p, s, position=0.1, cutter=config.cutter.home_mm) == "WITHDRAW"
    assert s[S.released] == 1.0 and s[S.control] == steps.POSITION_CONTROL
    # 1.6 mm back to the standoff at 8 mm/s (faster than the envelope's fastest head, A12):
    # the reference ramps 0.008 mm per sample
    step(p, s, position=0.1, cutter=config.cutter.home_mm)
    assert s[S.reference] == pytest.approx(0.1 - 0.008)
    assert step(p, s, position=-1.5, cutter=config.cutter.home_mm) == "DONE"
    assert s[S.success] == 1.0


def test_withdraw_goes_back_from_a_membrane_that_moved_back(config) -> None:
    p, s = insertion(config)
    follow_setpoint_until(p, s, "RELEASE", config.cutter.in_tube_mm)
    # the head moved back 1 mm since the start: the standoff (-1.5) is only 0.5 mm behind
    step(p, s, position=-1.0, cutter=config.cutter.home_mm)
    assert s[S.test_target] == pytest.approx(-1.0 - config.procedure.initial_gap_mm)
    step(p, s, position=-1.0, cutter=config.cutter.home_mm)
    assert s[S.reference] < -1.0  # away from the patient, never toward


def test_pause_rule_resumes_an_insertion_where_it_stopped(config) -> None:
    p, s = insertion(config)
    for _ in range(100):
        step(p, s, force=s[S.setpoint], cutter=config.cutter.in_tube_mm)
    depth = s[S.offset]
    assert step(p, s, force=s[S.setpoint] + 0.03, pause=True) == "PAUSED"
    assert s[S.cutter_target] == config.cutter.in_tube_mm
    for _ in range(50):
        step(p, s, force=s[S.setpoint], pause=True)
    assert s[S.offset] == depth  # frozen
    for _ in range(299):
        assert step(p, s, force=s[S.setpoint]) == "PAUSED"
    assert step(p, s, force=s[S.setpoint]) == "INSERTION"  # resume_dwell_s = 0.3 s
    step(p, s, force=s[S.setpoint])
    assert s[S.offset] == pytest.approx(0.05 * (1 - math.cos(math.pi * 101 / 1000)))
    assert s[S.offset] > depth


def test_pause_restarts_a_myringotomy_and_times_out(config) -> None:
    p, s = myringotomy(config)
    step(p, s, force=0.04, cutter=config.cutter.in_tube_mm)
    assert step(p, s, force=0.07, cutter=config.cutter.out_mm, pause=True) == "PAUSED"
    assert s[S.cutter_target] == config.cutter.in_tube_mm
    # 0.07 N: out of the 0.015 N band, inside the success thresholds: no resume, no abort
    assert run_until(p, s, "FAILED", force=0.07) == 2000  # pause_timeout_s = 2 s
    assert s[S.reason] == steps.REASON_PAUSE_TIMEOUT


def test_too_many_pauses_abort(config) -> None:
    few = with_overrides(config, {"procedure": {"max_pauses": 1}})
    p, s = insertion(few)
    assert step(p, s, force=0.04, pause=True) == "PAUSED"
    run_until(p, s, "INSERTION", force=s[S.setpoint])
    assert step(p, s, force=0.04, pause=True) == "FAILED"
    assert s[S.reason] == steps.REASON_TOO_MANY_PAUSES


def test_device_criteria_broken_in_c_d_abort(config) -> None:
    p, s = insertion(config)
    # 0.12 N above the reference is 0.064 mm of motion on the nominal membrane: beyond 50 um
    assert step(p, s, force=s[S.setpoint] + 0.12, cutter=config.cutter.in_tube_mm) == "FAILED"
    assert s[S.violation] == 1.0 and s[S.reason] == steps.REASON_CRITERIA


def test_procedure_timeout(config) -> None:
    short = with_overrides(config, {"procedure": {"timeout_s": 1.0}})
    p, s = approach(short)
    assert run_until(p, s, "FAILED", force=0.0) < 1000
    assert s[S.reason] == steps.REASON_TIMEOUT
