"""The one procedure outcome: finished, names, events, verdicts and spans, in the simulator and
the runtime alike."""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.plant.head import parse_head_motion, sine
from headmotion.procedure import outcome, steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import N_STATE, STATE, ControllerArrays
from headmotion.procedure.outcome import EVENT, N_EVENT, device_verdict, finished, state_spans
from headmotion.runtime import loop
from headmotion.runtime.devicesim import ReplayDevice
from headmotion.sim.procedure import (
    ProcedureScenario,
    interpret,
    procedure_outputs,
    simulate_procedure,
    step_limits,
)

PROCEDURE = STATE.procedure
SUPERVISOR = STATE.supervisor


@pytest.fixture(scope="module")
def config():
    return load_config()


def controller_state(step: int, mode: int, **fields: float) -> np.ndarray:
    """A controller state; ``sup__NAME`` are supervisor fields, the others the procedure's."""
    s = np.zeros(N_STATE)
    s[PROCEDURE + steps.STATE.step] = step
    s[SUPERVISOR + sup.STATE.mode] = mode
    for name, value in fields.items():
        if name.startswith("sup__"):
            s[SUPERVISOR + getattr(sup.STATE, name[len("sup__") :])] = value
        else:
            s[PROCEDURE + getattr(steps.STATE, name)] = value
    return s


@pytest.mark.parametrize(
    ("step", "mode", "retract", "expected"),
    [
        (steps.SETTLE, sup.ARMED, None, False),
        (steps.PAUSED, sup.ARMED, None, False),
        (steps.DONE, sup.ARMED, None, True),
        (steps.FAILED, sup.HOLD, None, True),
        (steps.FAILED, sup.DISABLE, None, True),
        (steps.FAILED, sup.RETRACT, (1.0, 0.5), False),  # still backing away
        (steps.FAILED, sup.RETRACT, (0.5, 0.5), True),
        (steps.DONE, sup.RETRACT, (1.0, 0.5), False),
        (steps.FAILED, sup.ARMED, None, True),  # failed, and no safe state left to settle
    ],
)
def test_finished(step, mode, retract, expected) -> None:
    fields = {}
    if retract is not None:
        fields = {"sup__retract_reference": retract[0], "sup__retract_target": retract[1]}
    assert finished(controller_state(step, mode, **fields)) is expected


def test_events_are_state_changes_and_new_alarms() -> None:
    assert outcome.event(-1, -1, 0, steps.IDLE, sup.ARMED, 0) == (True, 0)
    assert outcome.event(steps.IDLE, sup.ARMED, 0, steps.IDLE, sup.ARMED, 0) == (False, 0)
    stuck = sup.ALARM.force_stuck
    assert outcome.event(steps.SETTLE, 0, 0, steps.SETTLE, 0, stuck) == (True, stuck)
    # an alarm raised again the next sample is not new
    assert outcome.event(steps.SETTLE, 0, stuck, steps.SETTLE, 0, stuck) == (False, 0)
    assert outcome.state_name(steps.SETTLE, sup.ARMED) == "SETTLE"
    assert outcome.state_name(steps.FAILED, sup.RETRACT) == "RETRACT"


def test_the_event_log_counts_what_it_cannot_keep() -> None:
    events = np.zeros((2, N_EVENT))
    n = 0
    for k in range(3):
        n = outcome.log_event(events, n, k, steps.SETTLE, sup.ARMED, k)
    assert n == 3
    np.testing.assert_array_equal(events[:, EVENT.step], [0, 1])


@pytest.mark.parametrize(
    ("state", "hold_force", "success", "reason"),
    [
        (controller_state(steps.DONE, sup.ARMED, success=1.0), False, True, "completed"),
        (
            controller_state(steps.DONE, sup.ARMED),
            False,
            False,
            "the device's own success criteria were broken during (c)-(d)",
        ),
        (
            controller_state(
                steps.FAILED,
                sup.RETRACT,
                reason=steps.REASON_SAFETY,
                sup__cause=sup.ALARM.force_trip | sup.ALARM.stall,
            ),
            False,
            False,
            "the safety supervisor stopped the procedure: stall, force-trip",
        ),
        (  # a procedure that ended by its own rule does not list the trip it caused
            controller_state(
                steps.FAILED,
                sup.RETRACT,
                reason=steps.REASON_TIMEOUT,
                sup__cause=sup.ALARM.procedure_fault,
            ),
            False,
            False,
            steps.REASONS[steps.REASON_TIMEOUT],
        ),
        (
            controller_state(steps.FAILED, sup.RETRACT, held=1.0, sup__cause=sup.ALARM.operator),
            True,
            True,
            "held the contact force to the end",
        ),
        (
            controller_state(
                steps.FAILED,
                sup.RETRACT,
                held=1.0,
                reason=steps.REASON_SAFETY,
                sup__cause=sup.ALARM.operator | sup.ALARM.force_trip,
            ),
            True,
            False,
            "the safety supervisor stopped the procedure: force-trip, operator",
        ),
    ],
)
def test_device_verdict(state, hold_force, success, reason) -> None:
    verdict = device_verdict(state, hold_force)
    assert (verdict.success, verdict.reason) == (success, reason)


def test_state_spans_follow_the_events(config) -> None:
    result = simulate_procedure(config, Mode.FORCE_DOB, sine(0.05, 0.5))
    spans = state_spans(result.events, result.duration_s)
    assert next(iter(spans)) == "STANDOFF" and "DONE" in spans
    assert spans["STANDOFF"] == (0.0, pytest.approx(0.2))
    assert all(name in steps.STATE_NAMES for name in spans)
    # the paper's steps are the procedure states grouped
    assert list(result.step_times) == ["a", "b", "c", "d", "e"]
    assert result.step_times["a"][0] == spans["STANDOFF"][0]
    assert result.step_times["e"][1] == result.duration_s


class FailedWhileArmed(ControllerArrays):
    """A controller whose procedure has FAILED (no touch) while the supervisor is ARMED."""

    @classmethod
    def build(cls, *args, **kwargs) -> ControllerArrays:  # type: ignore[override]
        arrays = ControllerArrays.build(*args, **kwargs)
        fail(arrays.state)
        return arrays


def fail(state: np.ndarray) -> None:
    steps.fail(state, steps.REASON_NO_TOUCH, PROCEDURE)
    assert state[SUPERVISOR + sup.STATE.mode] == sup.ARMED


def test_failed_while_armed_ends_alike_in_the_simulator_and_the_runtime(config, monkeypatch):
    """Both decide with the one outcome: the procedure has finished (no safe state is left to
    settle), FAILED, unsuccessful, for the procedure's own reason; and the runtime, replaying
    the simulator's readings, sends the simulator's commands."""
    motion = parse_head_motion(config.procedure.head_motion)
    scenario = ProcedureScenario.build(config, Mode.FORCE_DOB, motion)
    fail(scenario.arrays.controller_s)
    max_steps, _ = step_limits(config)
    settle = 3000  # a longer record than the runtime's 0.5 s of settling
    out = procedure_outputs(max_steps, record=True)
    scenario.run(max_steps, settle, out)
    result = interpret(config, scenario, out, out.record[: settle + 1])
    # finished from the first sample on: the run ends after its settling steps
    assert result.duration_s == pytest.approx((settle + 1) * config.simulation.control_period_s)
    assert result.final_state == "FAILED" and not result.success
    assert result.reason == steps.REASONS[steps.REASON_NO_TOUCH]
    assert [event.state for event in result.events] == ["FAILED"]

    force = result.column("force_measured_n")
    device = ReplayDevice(
        config.simulation.control_period_s,
        result.column("t_s"),
        result.column("encoder_mm"),
        np.nan_to_num(force),
        np.isfinite(force).astype(float),
        result.column("cutter_mm"),
        lead=loop.WarmUpRule.from_config(config).window,
    )
    monkeypatch.setattr(loop, "ControllerArrays", FailedWhileArmed)
    run = loop.run_loop(device, config, Mode.FORCE_DOB, False, None, realtime=False)
    assert run.samples < settle  # it stopped by itself, before the record ran out
    assert (run.final_state, run.success, run.reason) == (
        result.final_state,
        result.success,
        result.reason,
    )
    assert [e["state"] for e in run.events if e["kind"] == "state"] == ["FAILED"]
    sent = run.samples - 1
    np.testing.assert_array_equal(device.commands[:sent], result.column("u_v")[:sent])
