"""The warm-up before the supervisor's timing checks are armed, against a fake clock.

:class:`~headmotion.runtime.loop.WarmUpRule` is derived from the supervisor's own timing
limits; these tests drive :func:`~headmotion.runtime.loop.synchronise` with a scripted device
and a clock that advances only when the loop sleeps or waits, so the expected exchange at
which it arms is computed from the rule by hand, and nothing is timed.
"""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.runtime import protocol as wire
from headmotion.runtime.device import DeviceError
from headmotion.runtime.loop import WarmUp, WarmUpRule, synchronise

FIELD = wire.FIELD


class FakeClock:
    def __init__(self) -> None:
        self.now = 1_000_000_000

    def __call__(self) -> int:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += round(seconds * 1e9)


class ScriptedDevice:
    """Answers exchange k (k = 1, 2, ...) when ``answered(k)``; an answer takes a tenth of
    a period, a missed one uses the whole wait."""

    def __init__(self, clock: FakeClock, period_ns: int, answered) -> None:
        self.clock = clock
        self.period_ns = period_ns
        self.answered = answered
        self.sample = np.zeros(wire.N_FIELDS)
        self.k = 0
        self.seqs: list[int] = []
        self.deadlines: list[int] = []

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        assert stage_v == 0.0 and not enable  # the drive stays off through the warm-up
        self.seqs.append(seq)

    def read(self, deadline_ns: int) -> bool:
        self.k += 1
        self.deadlines.append(deadline_ns)
        if self.answered(self.k):
            self.clock.now += self.period_ns // 10
            return True
        self.clock.now = max(self.clock.now, deadline_ns)
        return False


class Scratch:
    def __init__(self) -> None:
        self.samples = 0

    def sample(self, *args: float) -> float:
        self.samples += 1
        return 0.0


def warm(answered):
    config = load_config()
    ts = config.simulation.control_period_s
    clock = FakeClock()
    device = ScriptedDevice(clock, round(ts * 1e9), answered)
    scratch = Scratch()
    begun = clock.now
    start, seq = synchronise(device, config, scratch, clock=clock, sleep=clock.sleep)
    return config, device, scratch, start - begun, seq


def test_the_rule_is_the_supervisors_own_limits() -> None:
    config = load_config()
    rule = WarmUpRule.from_config(config)
    ts = config.simulation.control_period_s
    supervisor = config.supervisor
    assert rule.window == round(supervisor.overrun_window_s / ts) == 1000
    assert rule.max_unanswered == supervisor.max_overruns - 1 == 2  # three trip
    assert rule.in_a_row == supervisor.max_missing_samples + 1 == 4  # four missing are lost
    assert rule.limit == rule.window + round(config.runtime.answer_timeout_s / ts)


def test_a_host_that_keeps_time_arms_after_one_window() -> None:
    config, device, scratch, origin, seq = warm(lambda k: True)
    rule = WarmUpRule.from_config(config)
    assert seq == rule.window and device.seqs == list(range(1, rule.window + 1))
    assert scratch.samples == rule.window  # every warm-up sample ran through the scratch copy
    period_ns = round(config.simulation.control_period_s * 1e9)
    # each exchange waits until 0.9 of a period after its deadline on an unchanged schedule
    expected = [origin + 1_000_000_000 + k * period_ns + 9 * period_ns // 10 for k in device.seqs]
    assert device.deadlines == expected


def test_the_allowed_misses_in_the_window_still_arm_on_time() -> None:
    misses = {100, 500}  # two: fewer than the three that trip
    config, _, scratch, _, seq = warm(lambda k: k not in misses)
    assert seq == WarmUpRule.from_config(config).window
    assert scratch.samples == seq - len(misses)


def test_three_misses_wait_for_the_first_to_leave_the_window() -> None:
    misses = {10, 20, 30}
    config, _, _, _, seq = warm(lambda k: k not in misses)
    window = WarmUpRule.from_config(config).window
    assert seq == 10 + window  # the window (11 .. 1010) holds two


def test_a_miss_just_before_the_end_needs_a_run_of_answers_after_it() -> None:
    config = load_config()
    rule = WarmUpRule.from_config(config)
    miss = rule.window - 1
    config, _, _, _, seq = warm(lambda k: k != miss)
    assert seq == miss + rule.in_a_row


def test_a_host_that_cannot_keep_time_is_told_with_its_best_window() -> None:
    config = load_config()
    rule = WarmUpRule.from_config(config)
    ts = config.simulation.control_period_s
    clock = FakeClock()
    device = ScriptedDevice(clock, round(ts * 1e9), lambda k: k % 100 != 0)  # 10 a window
    with pytest.raises(DeviceError, match=r"best window of 1000 exchanges, 10 were not answered"):
        synchronise(device, config, Scratch(), clock=clock, sleep=clock.sleep)
    assert len(device.seqs) == rule.limit  # bounded: the window and answer_timeout_s more


def test_the_window_counts_slide_exactly() -> None:
    """The sliding count against a direct count over a random pattern."""
    rule = WarmUpRule(window=50, max_unanswered=2, in_a_row=4, limit=10_000)
    pattern = np.random.default_rng(18).random(2000) > 0.04
    state = WarmUp(rule)
    for k, answered in enumerate(pattern):
        armed = state.observe(bool(answered))
        last = pattern[max(0, k + 1 - rule.window) : k + 1]
        direct = (
            k + 1 >= rule.window
            and np.count_nonzero(~last) <= rule.max_unanswered
            and bool(np.all(pattern[k + 1 - rule.in_a_row : k + 1]))
        )
        assert armed == direct, k
        if armed:
            break
    else:
        pytest.fail("never armed")
