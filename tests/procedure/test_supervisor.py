"""The supervisor's detectors and safe states against hand-computed sequences.

Every expected value below is worked out by hand from the thresholds of the config, never
taken from the functions' own output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import load_config, with_overrides
from headmotion.procedure import supervisor as sup
from headmotion.procedure.supervisor import ALARM, PARAMS, STATE, Supervisor

S = STATE
TS = 0.001


@pytest.fixture()
def config():
    return load_config(preset="paper")


@pytest.fixture()
def blocks(config):
    supervisor = Supervisor.from_config(config)
    return supervisor.params(), supervisor.initial_state()


def feed(p, s, readings, valid=True):
    return [sup.screen_force(p, s, value, valid) for value in readings]


def test_alarm_bits_are_distinct_powers_of_two() -> None:
    bits = list(ALARM)
    assert len(set(bits)) == len(bits) == len(sup.ALARM_NAMES)
    assert all(b > 0 and b & (b - 1) == 0 for b in bits)
    assert sup.alarm_names(ALARM.force_stuck | ALARM.stall) == ["force-stuck", "stall"]


def test_params_come_from_the_config(config, blocks) -> None:
    p, _ = blocks
    ts = config.simulation.control_period_s
    assert p[PARAMS.trip_force] == config.supervisor.force_trip_n
    assert p[PARAMS.retract_step] == pytest.approx(config.supervisor.retract_speed_mm_s * ts)
    assert p[PARAMS.overrun_period] == pytest.approx(1.5e-3)
    assert p[PARAMS.rate_filter] == pytest.approx(math.exp(-ts / 0.01))


@pytest.mark.parametrize(
    ("reading", "valid", "alarm"),
    [
        (math.nan, True, ALARM.force_nonfinite),
        (math.inf, True, ALARM.force_nonfinite),
        (-math.inf, True, ALARM.force_nonfinite),
        (2.5, True, ALARM.force_range),
        (-2.01, True, ALARM.force_range),
        (0.04, False, ALARM.force_missing),
    ],
)
def test_bad_readings_are_rejected_without_touching_the_history(blocks, reading, valid, alarm):
    p, s = blocks
    feed(p, s, [0.040, 0.041])
    before = s.copy()
    assert sup.screen_force(p, s, reading, valid) == alarm
    assert s[S.force] == before[S.force] and s[S.force_previous] == before[S.force_previous]
    assert s[S.missing_force] == 1.0


def test_consecutive_rejects_past_the_limit_make_the_force_unknown(config, blocks) -> None:
    p, s = blocks
    feed(p, s, [0.04, 0.04])
    limit = config.supervisor.max_missing_samples  # 3: the fourth reject loses the force
    alarms = feed(p, s, [math.nan] * (limit + 1))
    assert [a & ALARM.force_lost for a in alarms] == [0] * limit + [ALARM.force_lost]


def test_spike_is_one_outlier_and_the_next_reading_is_accepted(config, blocks) -> None:
    p, s = blocks
    feed(p, s, [0.0400, 0.0402])
    # nominal noise 1 mN: one-step threshold 8 * 1 mN * sqrt(1 + 4 + 1) = 19.6 mN
    threshold = 8 * config.supervisor.nominal_noise_n * math.sqrt(6.0)
    assert sup.innovation_threshold(p, s, 1) == pytest.approx(threshold)
    assert sup.screen_force(p, s, 0.0404 + 0.025, True) == ALARM.force_outlier
    # back on the prediction two steps ahead, 0.0402 + 2 * 0.0002 = 0.0406
    assert sup.screen_force(p, s, 0.0406, True) == 0
    assert s[S.force] == pytest.approx(0.0406)
    assert s[S.force_previous] == pytest.approx(0.0402)


def test_step_is_an_outlier_then_a_force_step(blocks) -> None:
    p, s = blocks
    feed(p, s, [0.0400, 0.0400])
    bias = 0.030
    assert sup.screen_force(p, s, 0.0400 + bias, True) == ALARM.force_outlier
    assert sup.screen_force(p, s, 0.0400 + bias, True) & ALARM.force_step


def test_small_change_below_the_threshold_is_accepted(blocks) -> None:
    p, s = blocks
    feed(p, s, [0.0400, 0.0400])
    # accepted (no rejection, no trip); since issue 16 a change of 15 mN, 6.1 standard
    # deviations of the 2.45 mN innovation (above innovation_clip_sigmas = 5), is reported
    assert sup.screen_force(p, s, 0.0400 + 0.015, True) == ALARM.force_suspect
    assert s[S.force] == pytest.approx(0.055)


def test_stuck_reading_is_caught_after_stuck_samples(config, blocks) -> None:
    p, s = blocks
    n = config.supervisor.stuck_samples  # 25 identical readings
    alarms = feed(p, s, [0.0371] * n)
    assert [a & ALARM.force_stuck for a in alarms] == [0] * (n - 1) + [ALARM.force_stuck]


def test_stuck_detection_is_off_for_the_ideal_sensor() -> None:
    supervisor = Supervisor.from_config(load_config(preset="ideal"))
    p, s = supervisor.params(), supervisor.initial_state()
    assert not any(a & ALARM.force_stuck for a in feed(p, s, [0.0] * 100))


def test_a_fall_to_zero_is_separation_only_while_backing_away(blocks) -> None:
    p, s = blocks
    speed_step = 0.002  # 2 mm/s back at 1 kHz, beyond separation_speed_mm_s = 0.5
    for value, x in [(0.150, 1.000), (0.149, 1.000 - speed_step)]:
        sup.screen_position(p, s, x, True, TS)
        sup.screen_force(p, s, value, True)
    sup.screen_position(p, s, 1.0 - 2 * speed_step, True, TS)
    assert sup.screen_force(p, s, 0.0003, True) == 0  # the tube left the membrane
    assert sup.screen_force(p, s, 0.0001, True) == 0  # and the old slope is forgotten
    # the same fall with the stage at rest is a fault
    p2, s2 = (
        Supervisor.from_config(load_config()).params(),
        Supervisor.from_config(load_config()).initial_state(),
    )
    for value in (0.150, 0.149):
        sup.screen_position(p2, s2, 1.0, True, TS)
        sup.screen_force(p2, s2, value, True)
    sup.screen_position(p2, s2, 1.0, True, TS)
    assert sup.screen_force(p2, s2, 0.0003, True) == ALARM.force_outlier


def test_encoder_jump_is_rejected_once_and_re_anchors(blocks) -> None:
    p, s = blocks
    assert sup.screen_position(p, s, 0.500, True, TS) == 0
    assert sup.screen_position(p, s, 0.530, True, TS) == 0  # 0.03 mm: within 0.06 mm per sample
    assert sup.screen_position(p, s, 1.030, True, TS) == ALARM.encoder_jump
    assert s[S.rebase] == 1.0
    assert sup.screen_position(p, s, 1.031, True, TS) == 0  # judged against the jumped reading
    assert s[S.position] == 1.031
    # after a sample 5 periods late the stage may have moved 5 x 0.04 mm
    assert sup.screen_position(p, s, 1.031 + 0.2, True, 5 * TS) == 0


def test_overruns_count_within_the_window(config, blocks) -> None:
    p, s = blocks
    ts = config.simulation.control_period_s
    assert sup.screen_timing(p, s, ts) == 0
    assert sup.screen_timing(p, s, 1.4 * ts) == 0  # below 1.5 Ts
    assert sup.screen_timing(p, s, 2 * ts) == ALARM.overrun
    assert sup.screen_timing(p, s, 2 * ts) == ALARM.overrun
    assert sup.screen_timing(p, s, 2 * ts) == ALARM.overrun | ALARM.timing_lost  # the third
    assert sup.screen_timing(p, s, math.nan) & ALARM.overrun


def test_overrun_count_resets_after_the_window(config, blocks) -> None:
    p, s = blocks
    ts = config.simulation.control_period_s
    window = round(config.supervisor.overrun_window_s / ts)
    sup.screen_timing(p, s, 2 * ts)
    sup.screen_timing(p, s, 2 * ts)
    for _ in range(window + 1):
        sup.screen_timing(p, s, ts)
    assert sup.screen_timing(p, s, 2 * ts) == ALARM.overrun


def test_one_long_gap_loses_the_timing(config, blocks) -> None:
    p, s = blocks
    gap = config.supervisor.max_gap_s + 0.001
    assert sup.screen_timing(p, s, gap) == ALARM.overrun | ALARM.timing_lost


def test_saturation_and_stall(config, blocks) -> None:
    p, s = blocks
    sup.screen_position(p, s, 0.0, True, TS)
    limit = config.stage.command_limit_v
    n = config.supervisor.saturation_samples
    alarms = [sup.guard_command(p, s, limit) for _ in range(n)]
    assert alarms[-1] & ALARM.saturation and not alarms[-2] & ALARM.saturation
    # the stage does not move: the stall fires on the stall_samples-th sample beyond 1 V
    p, s = Supervisor.from_config(config).params(), Supervisor.from_config(config).initial_state()
    sup.screen_position(p, s, 0.0, True, TS)
    m = config.supervisor.stall_samples
    alarms = [sup.guard_command(p, s, 1.2) for _ in range(m)]
    assert alarms[-1] == ALARM.stall and alarms[-2] == 0
    assert s[S.command] == 1.2


def test_a_moving_stage_is_not_stalled(config, blocks) -> None:
    p, s = blocks
    for k in range(3 * config.supervisor.stall_samples):
        sup.screen_position(p, s, 0.001 * k, True, TS)  # 1 um per sample: beyond 0.5 um
        assert sup.guard_command(p, s, 2.0) == 0


def test_watch_loop_contact_lost_motion_excess_and_trip(config, blocks) -> None:
    p, s = blocks
    feed(p, s, [0.001, 0.001])
    n = config.supervisor.contact_lost_samples
    alarms = [sup.watch_loop(p, s, 0.02, True) for _ in range(n)]
    # force 1 mN < 5 mN: contact lost after 20; |0.001 - 0.02| = 19 mN inside the 25 mN band
    assert alarms[-1] == ALARM.contact_lost and alarms[-2] == 0
    assert sup.watch_loop(p, s, 0.04, False) == 0 and s[S.low_force] == 0.0
    p, s = Supervisor.from_config(config).params(), Supervisor.from_config(config).initial_state()
    feed(p, s, [0.066, 0.066])
    m = config.supervisor.follow_samples
    alarms = [sup.watch_loop(p, s, 0.04, True) for _ in range(m)]  # 26 mN off: beyond 25
    assert alarms[-1] == ALARM.motion_excess and alarms[-2] == 0
    # the trip looks 50 ms ahead along the low-passed rate: at 0.30 N rising at 1 N/s
    s[S.force] = 0.30
    s[S.force_rate] = 1.0
    assert sup.watch_loop(p, s, 0.30, False) == ALARM.force_trip  # 0.30 + 0.05 > 0.32
    s[S.force_rate] = 0.3
    assert sup.watch_loop(p, s, 0.30, False) == 0  # 0.315 < 0.32


def test_force_rate_is_the_low_passed_difference(config, blocks) -> None:
    p, s = blocks
    pole = math.exp(-config.simulation.control_period_s / config.supervisor.force_rate_filter_s)
    feed(p, s, [0.040, 0.041, 0.042])
    rate = 0.0
    for _ in range(2):  # two accepted differences of 1 mN per ms
        rate = pole * rate + (1 - pole) * 1.0
    assert s[S.force_rate] == pytest.approx(rate)


@pytest.mark.parametrize(
    ("latched", "in_contact", "mode"),
    [
        (0, False, sup.HOLD),
        (0, True, sup.RETRACT),
        (ALARM.force_stuck, False, sup.RETRACT),
        (ALARM.force_step, False, sup.RETRACT),
        (ALARM.force_lost, True, sup.RETRACT),
        (ALARM.stall, False, sup.DISABLE),
        (ALARM.stall, True, sup.RETRACT),
        (ALARM.stall | ALARM.force_lost, False, sup.RETRACT),
        (ALARM.position_lost, True, sup.DISABLE),
        (ALARM.saturation, False, sup.HOLD),
        (ALARM.overrun | ALARM.timing_lost, True, sup.RETRACT),
    ],
)
def test_the_one_rule(latched, in_contact, mode) -> None:
    assert sup.safe_state_for(latched, in_contact) == mode


def test_safe_states_only_escalate(blocks) -> None:
    _, s = blocks
    sup.enter_safe_state(s, sup.RETRACT, ALARM.force_trip)
    sup.enter_safe_state(s, sup.HOLD, ALARM.operator)
    assert s[S.mode] == sup.RETRACT and s[S.cause] == ALARM.force_trip
    sup.enter_safe_state(s, sup.DISABLE, ALARM.retract_timeout)
    assert s[S.mode] == sup.DISABLE


def test_retract_ramps_back_and_follows_the_head_while_in_contact(config, blocks) -> None:
    p, s = blocks
    sup.screen_position(p, s, 0.50, True, TS)
    step = config.supervisor.retract_speed_mm_s * config.simulation.control_period_s  # 0.03
    distance = config.supervisor.retract_distance_mm  # 5 mm
    first = sup.retract_reference(p, s, 0.48, False)
    assert first == pytest.approx(0.50 - step)
    assert s[S.retract_target] == pytest.approx(0.50 - distance)
    # following: the head estimate moved 0.1 mm toward the device, the reference with it
    second = sup.retract_reference(p, s, 0.38, True)
    assert second == pytest.approx(0.50 - 2 * step - 0.1)
    # without following it never passes its target
    for _ in range(1000):
        last = sup.retract_reference(p, s, 0.38, False)
    assert last == pytest.approx(s[S.retract_target])


def test_retract_gives_up_only_when_disabling_is_better(config, blocks) -> None:
    p, s = blocks
    sup.screen_position(p, s, 0.50, True, TS)
    sup.retract_reference(p, s, 0.5, False)
    s[S.retract_elapsed] = round(config.supervisor.retract_timeout_s / 1e-3)
    assert sup.retract_timed_out(p, s, in_contact=False)
    assert not sup.retract_timed_out(p, s, in_contact=True)  # force known: keep trying
    s[S.latched] = ALARM.force_lost
    assert sup.retract_timed_out(p, s, in_contact=True)


def test_a_finished_retract_with_the_force_unknown_ends_in_the_controlled_stop(
    config, blocks
) -> None:
    """With the force unknown, a retract that reached its target holds the stage on the encoder
    alone; an encoder drifting toward the device would make that hold creep into the membrane
    unseen (issue 16: a drift of -1.6 mm/s and a 6-sample dropout pressed 29 N), so it ends
    in the controlled stop. With the force known, a finished retract stays, ready to recover."""
    p, s = blocks
    sup.screen_position(p, s, 0.50, True, TS)
    s[S.latched] = ALARM.force_lost
    assert not sup.retract_timed_out(p, s, in_contact=False)  # the trip's sample: not begun
    distance = config.supervisor.retract_distance_mm
    steps_back = round(distance / (config.supervisor.retract_speed_mm_s * TS))
    for _ in range(steps_back - 2):
        sup.retract_reference(p, s, 0.5, False)
    assert not sup.retract_timed_out(p, s, in_contact=False)  # still on its way back
    for _ in range(4):
        sup.retract_reference(p, s, 0.5, False)
    assert s[S.retract_reference] == pytest.approx(0.50 - distance)
    assert sup.retract_timed_out(p, s, in_contact=False)
    s[S.latched] = ALARM.force_trip  # the force known: the finished retract holds
    assert not sup.retract_timed_out(p, s, in_contact=False)


def test_a_retract_at_the_end_of_travel_still_touching_stops_open_loop(config, blocks) -> None:
    """A drifting encoder: the reading has backed the reference to the end of the travel
    (10 mm behind 0) while the force still says the membrane, which no head of the envelope
    (2 mm) allows: the encoder is wrong, and the controlled stop backs away without it."""
    p, s = blocks
    sup.screen_position(p, s, 0.50, True, TS)
    sup.retract_reference(p, s, 0.5, True)
    assert not sup.retract_timed_out(p, s, in_contact=True)  # on its way back: keep trying
    for _ in range(2000):  # 30 mm/s for 2 s: 10.5 mm back, pinned at the end of the travel
        sup.retract_reference(p, s, 0.5, True)
    assert s[S.retract_reference] == config.stage.travel_min_mm
    assert sup.retract_timed_out(p, s, in_contact=True)
    assert not sup.retract_timed_out(p, s, in_contact=False)  # left the membrane: done


def test_rearm_needs_a_safe_state_and_no_trip_now(blocks) -> None:
    _, s = blocks
    assert not sup.rearm(s, 0)  # already armed
    sup.enter_safe_state(s, sup.RETRACT, ALARM.force_trip)
    s[S.latched] = ALARM.force_trip
    assert not sup.rearm(s, ALARM.force_trip)
    assert sup.rearm(s, ALARM.force_outlier)  # a rejected sample is no trip
    assert s[S.mode] == sup.ARMED and s[S.latched] == 0.0


def test_self_test_tare_shifts_the_history(blocks) -> None:
    p, s = blocks
    feed(p, s, [0.010, 0.011])
    sup.apply_self_test(s, 0.0105, 0.0008)
    assert s[S.force] == pytest.approx(0.0005)
    assert s[S.force_previous] == pytest.approx(-0.0005)
    # the innovation now scales with the measured noise: 8 * 0.8 mN * sqrt(6)
    assert sup.innovation_threshold(p, s, 1) == pytest.approx(8 * 0.0008 * math.sqrt(6))
    # tared history 0.0005 after -0.0005: the prediction is 0.0015, a raw 0.012
    assert sup.screen_force(p, s, 0.012, True) == 0
    assert s[S.force] == pytest.approx(0.0015)
    assert sup.screen_force(p, s, 0.0125 + 0.0105 + 0.020, True) == ALARM.force_outlier


def test_separation_speed_comes_from_the_config(config) -> None:
    slow = with_overrides(config, {"supervisor": {"separation_speed_mm_s": 5.0}})
    p = Supervisor.from_config(slow).params()
    assert p[PARAMS.separation_speed] == 5.0
    assert np.all(np.isfinite(p))
