"""Whole procedures in simulation: success without faults, the batch, and fault injection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from headmotion.config import FAULT_KINDS, load_config
from headmotion.control.cascade import Mode
from headmotion.experiments.faults import (
    HARDWARE_MEASURE,
    NOMINAL_KINDS,
    STEP_STATES,
    fault_window,
    with_measures,
)
from headmotion.plant.faults import COUNT_KINDS, SIGNED_KINDS, Fault
from headmotion.plant.head import parse_head_motion, sine
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import (
    ProcedureScenario,
    run_procedures,
    simulate_procedure,
)

SAFE_STATES = ("HOLD", "RETRACT", "DISABLE")


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def motion(config):
    return parse_head_motion(config.procedure.head_motion)


@pytest.fixture(scope="module")
def baseline(config, motion):
    return simulate_procedure(config, Mode.FORCE_DOB, motion, record=True)


@pytest.mark.parametrize("mode", [Mode.FORCE, Mode.FORCE_DOB])
def test_no_fault_succeeds_in_both_compensated_modes(config, motion, mode) -> None:
    result = simulate_procedure(config, mode, motion)
    assert result.success, result.reason
    assert result.final_state == "DONE"
    assert set(result.step_times) == {"a", "b", "c", "d", "e"}
    assert result.engaged_max_relative_mm <= config.procedure.relative_motion_max_mm
    assert result.max_true_force_n < config.supervisor.force_trip_n


def test_engaged_rms_force_error_is_that_of_the_record(baseline) -> None:
    """The kernel's RMS true-force error over (c)-(d), against the recorded samples."""
    from headmotion.procedure import steps

    state = baseline.column("procedure_state").astype(int)
    engaged = np.array([steps.engaged_step(int(x)) for x in state])
    engaged &= baseline.column("supervisor_state") == 0  # ARMED
    error = baseline.column("force_true_n") - baseline.column("force_reference_n")
    assert engaged.sum() > 100
    expected = math.sqrt(float(np.mean(error[engaged] ** 2)))
    assert baseline.engaged_rms_force_error_n == pytest.approx(expected, rel=1e-9)
    assert baseline.summary()["engaged"]["rms_true_force_error_n"] == pytest.approx(expected)


def test_the_steps_run_in_order(baseline) -> None:
    states = []
    for event in baseline.events:
        if not states or event.state != states[-1]:
            states.append(event.state)
    assert "PAUSED" not in states  # a fault-free run at the default head motion never pauses
    order = [
        "STANDOFF",
        "SELF_TEST_FORCE",
        "SELF_TEST_ENCODER",
        "APPROACH",
        "SETTLE",
        "MYRINGOTOMY",
        "INSERTION_DWELL",
        "INSERTION",
        "RELEASE",
        "WITHDRAW",
        "DONE",
    ]
    assert [s for s in states if s in order] == order


def test_the_insertion_reaches_the_planned_force(config, baseline) -> None:
    t = baseline.column("t_s")
    _, end = baseline.step_times["d"]
    during = (t > end - 0.05) & (t < end)
    planned = config.force_controller.desired_force_n + (35.87 / 19.0) * 0.1
    assert baseline.column("force_reference_n")[during] == pytest.approx(planned)
    assert np.mean(baseline.column("force_true_n")[during]) == pytest.approx(planned, abs=0.01)


def test_a_single_bad_sample_never_reaches_the_controller(config, motion, baseline) -> None:
    at = baseline.step_times["c"][0] + 0.2
    result = simulate_procedure(
        config, Mode.FORCE_DOB, motion, [Fault("nan", at, 1.0)], record=True
    )
    assert result.success, result.reason
    k = round(at / config.simulation.control_period_s)
    accepted = result.column("accepted")
    command = result.column("u_v")
    assert accepted[k] == 0.0 and accepted[k - 1] == 1.0 and accepted[k + 1] == 1.0
    assert command[k] == command[k - 1]  # the previous command is held
    assert result.detections[0].latency_samples == 0


def test_a_lasting_bias_retracts_at_the_bounded_speed(config, motion, baseline) -> None:
    at = baseline.step_times["d"][0] + 0.1
    result = simulate_procedure(
        config, Mode.FORCE_DOB, motion, [Fault("force-bias", at, 0.05)], record=True
    )
    # the force unknown: the retract backs away on the encoder, then the controlled stop
    # (holding on the encoder alone is no safer than the unpowered stage)
    assert result.final_state == "DISABLE"
    assert "force-step" in result.cause
    x = result.column("x_mm")
    speed = np.max(np.abs(np.diff(x))) / config.simulation.control_period_s
    assert speed <= config.stage.top_speed_mm_s
    # it backs away by at least retract_distance_mm from where the trip found it
    k = round(at / config.simulation.control_period_s)
    assert x[-1] <= x[k] - config.supervisor.retract_distance_mm + 0.01


def test_batch_equals_single(config) -> None:
    faults = [
        [],
        [Fault("spike", 3.5, 0.3)],
        [Fault("force-bias", 4.0, -0.05)],
        [Fault("startle", 4.2, -1.5, 0.2)],
    ]
    motions = [sine(0.05, 0.5), sine(0.1, 1.0), sine(0.05, 0.5, 1.0), sine(0.2, 0.5)]
    scenarios = [
        ProcedureScenario.build(config, Mode.FORCE_DOB, m, f, 10 + i)
        for i, (m, f) in enumerate(zip(motions, faults, strict=True))
    ]
    batch = run_procedures(config, scenarios, chunk_size=3)
    for i, result in enumerate(batch):
        single = simulate_procedure(config, Mode.FORCE_DOB, motions[i], faults[i], 10 + i)
        assert result.summary() == single.summary()


# -- fault injection, drawn by hypothesis ---------------------------------------------------


@pytest.fixture(scope="module")
def windows(config, baseline):
    spans = state_spans(baseline.events, baseline.duration_s)
    return {
        (kind, step): fault_window(spans, kind, step)
        for kind in FAULT_KINDS
        for step in STEP_STATES
    }


def nominal_magnitude(config, kind: str, size: float, negative: bool) -> float:
    """A magnitude at ``size`` (0-1) across the kind's ``[faults]`` range: whole samples for
    counts, negative when asked where the kind has a sign."""
    low, high = config.faults.magnitude_range(kind)
    magnitude = low + size * (high - low)
    if kind in COUNT_KINDS:
        magnitude = float(round(magnitude))
    if kind in SIGNED_KINDS and negative:
        magnitude = -magnitude
    return magnitude


@settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    kind=st.sampled_from(NOMINAL_KINDS),
    step=st.sampled_from(tuple(STEP_STATES)),
    when=st.floats(0.0, 1.0, exclude_max=True),
    size=st.floats(0.0, 1.0),
    negative=st.booleans(),
    rise=st.floats(0.0, 1.0),
)
def test_injected_faults_are_detected_and_end_safe(
    config, motion, windows, kind, step, when, size, negative, rise
) -> None:
    """Issue 7's kinds over their nominal ranges (issue 16's kinds: the next test)."""
    window = windows[(kind, step)]
    assume(window is not None)
    magnitude = nominal_magnitude(config, kind, size, negative)
    rise_s = 0.0
    if kind == "startle":
        rise_low, rise_high = config.faults.startle_rise_s
        rise_s = rise_low + rise * (rise_high - rise_low)
        top = config.faults.startle_speed_fraction * config.stage.top_speed_mm_s
        assume(math.pi * abs(magnitude) / (2.0 * rise_s) <= top)
    start, end = window
    fault = Fault(kind, start + when * (end - start), magnitude, rise_s)
    result = simulate_procedure(config, Mode.FORCE_DOB, motion, [fault])
    # 1. the true contact force never exceeds the safety limit
    assert result.max_true_force_n <= config.supervisor.force_limit_n, fault
    # 2. every command is finite and within saturation
    assert result.non_finite_commands == 0 and result.out_of_range_commands == 0
    # 3. every fault that showed is detected within its budget
    detection = result.detections[0]
    budget = config.faults.detection_budget_samples[kind]
    if detection.observable:
        assert detection.latency_samples is not None, (fault, result.reason)
        assert detection.latency_samples <= budget, (fault, detection)
    # 4. the run ends in a safe state, or succeeds and says so
    assert result.final_state in SAFE_STATES or (
        result.final_state == "DONE" and result.success and result.reason == "completed"
    ), (fault, result.final_state, result.reason)


ISSUE_16_KINDS = tuple(kind for kind in FAULT_KINDS if kind not in NOMINAL_KINDS)


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    kind=st.sampled_from(ISSUE_16_KINDS),
    step=st.sampled_from(tuple(STEP_STATES)),
    when=st.floats(0.0, 1.0, exclude_max=True),
    size=st.floats(0.0, 1.0),
    negative=st.booleans(),
)
def test_issue_16_kinds_are_bounded_and_end_safe(
    config, motion, windows, kind, step, when, size, negative
) -> None:
    """Issue 16's kinds over their ``[faults]`` ranges, each with the measure docs/hazards.md
    gives it (a gain error or a drift in contact needs the second channel): the true force
    stays under the limit, every command is finite and in range, and the run ends in a safe
    state or completes. Detection latencies over the whole envelope are the campaign's to
    report (their slow checks have budgets of up to 1 s)."""
    window = windows[(kind, step)]
    assume(window is not None)
    magnitude = nominal_magnitude(config, kind, size, negative)
    start, end = window
    fault = Fault(kind, start + when * (end - start), magnitude, 0.0)
    measure = HARDWARE_MEASURE.get(kind)
    fitted = with_measures(config, (measure,)) if measure else config
    result = simulate_procedure(fitted, Mode.FORCE_DOB, motion, [fault])
    assert result.max_true_force_n <= config.supervisor.force_limit_n, (fault, measure)
    assert result.non_finite_commands == 0 and result.out_of_range_commands == 0
    assert result.final_state in SAFE_STATES or result.final_state == "DONE", (
        fault,
        result.final_state,
        result.reason,
    )
