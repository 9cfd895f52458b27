"""The device controller: rejected samples, operator requests, and config checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import load_config, with_overrides
from headmotion.control import cascade
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import (
    STATE,
    ControllerArrays,
    check_procedure_config,
)

TS = 0.001


@pytest.fixture()
def config():
    return load_config()


def sample(c: ControllerArrays, position=-1.5, force=0.0, request=sup.REQUEST_NONE, **kw):
    return c.sample(
        position,
        force,
        kw.get("position_valid", True),
        kw.get("force_valid", True),
        kw.get("period", TS),
        kw.get("cutter", -0.3),
        request,
    )


def state(c: ControllerArrays) -> tuple[str, str]:
    return (
        steps.STATE_NAMES[int(c.procedure_s[steps.STATE.step])],
        sup.MODE_NAMES[int(c.supervisor_s[sup.STATE.mode])],
    )


def test_starts_at_the_standoff_holding_position(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    command = sample(c)
    assert state(c) == ("STANDOFF", "ARMED")
    assert command == pytest.approx(0.0, abs=1e-12)  # at the reference, at rest
    assert c.state[STATE.accepted] == 1.0 and c.state[STATE.enable] == 1.0


@pytest.mark.parametrize(
    "bad",
    [
        {"force": math.nan},
        {"force": math.inf},
        {"force": 5.0},
        {"force_valid": False},
        {"position": math.nan},
        {"position_valid": False},
        {"period": 3 * TS},
    ],
)
def test_a_bad_sample_holds_the_command_and_leaves_the_controller_alone(config, bad) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    for k in range(5):
        previous = sample(c, position=-1.5 + 1e-4 * k, force=0.001 * (k % 2))
    cascade_state = c.cascade_s.copy()
    procedure_state = c.procedure_s.copy()
    readings = {"position": -1.4995, "force": 0.0} | bad
    command = sample(c, **readings)
    assert command == previous
    assert c.state[STATE.accepted] == 0.0
    assert np.array_equal(c.cascade_s, cascade_state)
    assert np.array_equal(c.procedure_s, procedure_state)
    assert state(c)[1] == "ARMED"  # one bad sample is no trip


def test_operator_requests(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5, auto_start=False)
    sample(c, request=sup.REQUEST_START)
    sample(c)
    assert state(c) == ("STANDOFF", "ARMED")
    sample(c, request=sup.REQUEST_HOLD)
    assert state(c) == ("FAILED", "HOLD")  # out of contact: HOLD as asked
    assert int(c.supervisor_s[sup.STATE.cause]) & sup.ALARM.operator
    sample(c, request=sup.REQUEST_RETRACT)
    assert state(c)[1] == "RETRACT"  # a safe state escalates, never the other way
    sample(c, request=sup.REQUEST_REARM)
    assert state(c) == ("IDLE", "ARMED")
    assert c.supervisor_s[sup.STATE.latched] == 0.0


def test_start_request_when_not_automatic(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE, -1.5, auto_start=False)
    for _ in range(10):
        sample(c)
    assert state(c) == ("IDLE", "ARMED")
    sample(c, request=sup.REQUEST_START)
    sample(c)
    assert state(c) == ("STANDOFF", "ARMED")


def test_the_force_unknown_retracts_and_never_re_arms_while_unknown(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    for _ in range(3):
        sample(c)
    for _ in range(config.supervisor.max_missing_samples + 1):
        sample(c, force=math.nan)
    assert state(c) == ("FAILED", "RETRACT")
    assert int(c.supervisor_s[sup.STATE.cause]) & sup.ALARM.force_lost
    sample(c, force=math.nan, request=sup.REQUEST_REARM)
    assert state(c)[1] == "RETRACT"  # the NaN is still there: refused


def test_the_retract_moves_the_stage_reference_back(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    sample(c)
    sample(c, request=sup.REQUEST_RETRACT)
    references = []
    for _ in range(5):
        sample(c)
        references.append(c.cascade_s[cascade.STATE.hold_position])
    step = config.supervisor.retract_speed_mm_s * TS
    assert np.diff(references) == pytest.approx([-step] * 4)


def test_disable_is_a_controlled_stop_then_zero_with_the_drive_off(config) -> None:
    """Issue 16: DISABLE first backs away open-loop as far as the drive's own watchdog does
    (watchdog_retract_mm at watchdog_retract_v: 5 mm at 3 V x 4 mm/s per V is 417 samples),
    then sends 0 with the drive off; the screening goes on throughout."""
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    sample(c)
    c.supervisor_s[sup.STATE.latched] = sup.ALARM.stall
    sup.enter_safe_state(c.supervisor_s, sup.DISABLE, sup.ALARM.stall)
    runtime, stage = config.runtime, config.stage
    speed = runtime.watchdog_retract_v * stage.gain_mm_per_v_s2 / stage.pole_rad_s
    n_stop = round(runtime.watchdog_retract_mm / speed / TS)
    assert n_stop == 417
    commands, enables = [], []
    for _ in range(n_stop + 3):
        commands.append(sample(c, position=-1.5))
        enables.append(c.state[STATE.enable])
    assert commands[:n_stop] == [-runtime.watchdog_retract_v] * n_stop
    assert enables[:n_stop] == [1.0] * n_stop
    assert commands[n_stop:] == [0.0] * 3 and enables[n_stop:] == [0.0] * 3
    sample(c, position=float("nan"))  # the alarms keep running after the stop
    assert c.state[STATE.alarms] != 0.0


def test_mode_none_is_refused(config) -> None:
    with pytest.raises(UserError, match="needs a compensation mode"):
        ControllerArrays.build(config, Mode.NONE, 0.0)


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        (
            {"procedure": {"touch_threshold_n": 0.6}},
            "procedure.touch_threshold_n = 0.6 N must be below force_controller.desired_force_n",
        ),
        (
            {"supervisor": {"force_trip_n": 0.6}},
            "supervisor.force_trip_n = 0.6 N must be below supervisor.force_limit_n = 0.5 N",
        ),
        (
            {"procedure": {"insertion_depth_mm": 0.2}},
            "the insertion force",
        ),
        (
            {"supervisor": {"retract_speed_mm_s": 45.0}},
            "supervisor.retract_speed_mm_s = 45.0 mm/s must be below the stage's top speed 40",
        ),
        (
            {"procedure": {"encoder_test_tolerance_mm": 0.06}},
            "procedure.encoder_test_tolerance_mm = 0.06 mm must be below",
        ),
    ],
)
def test_procedure_config_must_fit_the_safety_limits(config, overrides, fragment) -> None:
    bad = with_overrides(config, overrides)
    with pytest.raises(UserError) as info:
        check_procedure_config(bad)
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"procedure": {"approach_speed_mm_s": -1.0}}, "procedure.approach_speed_mm_s = -1.0"),
        ({"supervisor": {"stuck_samples": 1}}, "supervisor.stuck_samples = 1"),
        ({"cutter": {"out_mm": -0.5}}, "cutter.out_mm = -0.5"),
        ({"faults": {"spike_n": [0.5, 0.1]}}, "faults.spike_n"),
        ({"faults": {"detection_budget_samples": {"smoke": 1}}}, "unknown fault kind 'smoke'"),
    ],
)
def test_out_of_range_values_are_config_errors(config, overrides, fragment) -> None:
    with pytest.raises(UserError) as info:
        with_overrides(config, overrides)
    assert fragment in str(info.value)
