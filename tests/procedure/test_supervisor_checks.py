"""The checks of issue 16 against closed forms and independent references.

The variance bound is checked against scipy's chi-square distribution; the negative-force and
cross-check thresholds against the variance of a first-order low-pass of white noise worked out
by hand; the travel bounds against the envelope's numbers. No expected value is taken from the
functions' own output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from headmotion.config import load_config
from headmotion.procedure import supervisor as sup
from headmotion.procedure.supervisor import ALARM, PARAMS, STATE, Supervisor

TS = 0.001
SIGMA = 0.001


@pytest.fixture()
def config():
    return load_config(preset="paper")


def after_self_test(config, second: bool = False):
    """A supervisor after a self-test that measured a zero of 0 and a noise of 1 mN."""
    if second:
        config = config.model_copy(
            update={"safety": config.safety.model_copy(update={"second_sensor": True})}
        )
    supervisor = Supervisor.from_config(config)
    p, s = supervisor.params(), supervisor.initial_state()
    sup.apply_self_test(s, 0.0, SIGMA)
    return p, s


def test_the_variance_bound_is_a_rare_f_distribution_tail() -> None:
    """A window of 200 squared innovations against a self-test of 200 samples: their ratio
    (each over its degrees of freedom) is F(200, 199) (scipy). The log-normal bound,
    200 exp(6 sqrt(2/200 + 2/199)) = 468, has the exact tail 1.8e-9 per window (a false
    alarm once in about 3 years of contact at 1 kHz); at 5 standard deviations it would be
    3.9e-7 (once in 6 days)."""
    bound = sup.variance_limit(200, 6.0, 200)
    assert bound == pytest.approx(200 * math.exp(6 * math.sqrt(2 / 200 + 2 / 199)))
    assert bound == pytest.approx(468.0, abs=1.0)
    assert 1e-9 < stats.f.sf(bound / 200, 200, 199) < 1e-8
    assert stats.f.sf(sup.variance_limit(200, 5.0, 200) / 200, 200, 199) > 1e-7


def test_white_noise_of_the_self_tests_level_passes_and_more_noise_trips(config) -> None:
    rng = np.random.default_rng(7)
    p, s = after_self_test(config)
    healthy = 0.04 + SIGMA * rng.standard_normal(20_000)  # 20 s, 100 windows
    alarms = 0
    for value in healthy:
        alarms |= sup.screen_force(p, s, value, True)
    assert not alarms & (ALARM.force_noise | ALARM.force_step | ALARM.force_outlier)
    # noise x2: each capped square min(4 z^2, 9) has the mean
    # (z standard normal: 4 (P(|z|<1.5) - 2 x 1.5 phi(1.5)) + 9 P(|z|>1.5) = 3.11), so a
    # window sums to about 623, a third above the bound of 468
    capped = 4 * (stats.chi2.cdf(2.25, 1) - 3 * stats.norm.pdf(1.5)) + 9 * 2 * stats.norm.sf(1.5)
    assert 200 * capped > sup.variance_limit(200, 6.0, 200) * 1.2
    p, s = after_self_test(config)
    first = None
    for k, value in enumerate(0.04 + 2.0 * SIGMA * rng.standard_normal(2_000)):
        if sup.screen_force(p, s, value, True) & ALARM.force_noise:
            first = k
            break
    assert first is not None and first < 2 * config.supervisor.variance_window_samples + 2


def test_a_spike_under_the_outlier_threshold_does_not_bend_the_prediction(config) -> None:
    """The issue's 15-19 mN spike: before, the slope it bent put the next readings 30 mN off
    their prediction (an outlier, then a step, then RETRACT). On a ramp of 0.1 mN a sample
    (an insertion) without noise, the spike is repaired and nothing trips."""
    p, s = after_self_test(config)
    ramp = [0.04 + 1e-4 * k for k in range(60)]
    for spike in (0.015, 0.017, 0.019, -0.019):
        p, s = after_self_test(config)
        readings = list(ramp)
        readings[30] += spike
        alarms = [sup.screen_force(p, s, value, True) for value in readings]
        trips = ALARM.force_outlier | ALARM.force_step
        assert not any(a & trips for a in alarms), spike
        assert alarms[30] & ALARM.force_suspect  # 15 mN is 6.1 sigma of the 2.45 mN
        # the history is back on the ramp: F_59 and its slope
        assert s[STATE.force] == pytest.approx(ramp[-1], abs=1e-12)
        assert s[STATE.force] - s[STATE.force_previous] == pytest.approx(1e-4, abs=1e-12)


def test_a_change_of_slope_at_the_touch_is_kept(config) -> None:
    """P_fn has relative degree one: at the touch the force's slope jumps (24 N/s per mm/s).
    A jump of 12 mN a sample is suspect, but the next reading lies on the new line, so the
    reading is kept and the slope followed."""
    p, s = after_self_test(config)
    readings = [0.0] * 20 + [0.012 * k for k in range(1, 15)]
    alarms = [sup.screen_force(p, s, value, True) for value in readings]
    assert not any(a & (ALARM.force_outlier | ALARM.force_step) for a in alarms)
    assert s[STATE.force] == pytest.approx(readings[-1])
    assert s[STATE.force] - s[STATE.force_previous] == pytest.approx(0.012)


def test_a_mean_force_below_zero_is_a_sensor_fault(config) -> None:
    """The tube cannot pull. The low-pass of time constant tau = 50 ms has the pole
    a = exp(-Ts / tau); white noise through it keeps (1 - a)/(1 + a) of its variance, and the
    tare adds Ts/self_test_s. A drift of -r N/s from t = 0 passes through a first-order lag
    as -r (t - tau (1 - e^(-t/tau))); it crosses -6 sigma_mean where that equals it (solved
    with scipy), within the discretisation's 2 ms."""
    tau = config.supervisor.force_mean_filter_s
    a = math.exp(-TS / tau)
    spread = SIGMA * math.sqrt((1 - a) / (1 + a) + TS / config.procedure.self_test_s)
    p, s = after_self_test(config)
    assert p[PARAMS.mean_variance] * SIGMA**2 == pytest.approx(spread**2)
    rng = np.random.default_rng(3)
    for value in SIGMA * rng.standard_normal(10_000):  # 10 s of a healthy sensor at rest
        assert not sup.screen_force(p, s, value, True) & ALARM.force_negative
    for rate in (0.05, 0.2):
        p, s = after_self_test(config)
        crossed = None
        for k in range(1, 2000):
            if sup.screen_force(p, s, -rate * k * TS, True) & ALARM.force_negative:
                crossed = k * TS
                break

        def lag(t: float, rate: float = rate) -> float:
            return rate * (t - tau * (1.0 - math.exp(-t / tau))) - 6 * spread

        expected = optimize.brentq(lag, 1e-6, 1.0)
        assert crossed == pytest.approx(expected, abs=2 * TS)


def test_the_second_channel_is_cross_checked(config) -> None:
    """Two healthy channels of 1 mN each: the low-passed difference has the standard
    deviation sqrt(2) sigma sqrt((1 - a)/(1 + a)); 6 of it plus 5 % of the force is allowed.
    A first channel reading 0.4 of the force at 0.2 N is off by 120 mN: caught at once."""
    p, s = after_self_test(config, second=True)
    rng = np.random.default_rng(5)
    for k in range(5000):
        true = 0.2 * min(k / 2000, 1.0)
        sup.screen_force(p, s, true + SIGMA * rng.standard_normal(), True)
        s[STATE.second_force] = true + SIGMA * rng.standard_normal()
        s[STATE.second_valid] = 1.0
        assert sup.screen_second_force(p, s) == 0
    p, s = after_self_test(config, second=True)
    first = None
    for k in range(100):
        sup.screen_force(p, s, 0.4 * 0.2, True)
        s[STATE.second_force] = 0.2
        s[STATE.second_valid] = 1.0
        if sup.screen_second_force(p, s) & ALARM.force_disagree:
            first = k
            break
    # after k + 1 samples the low-passed difference is 0.12 N x (1 - a^(k+1))
    a = math.exp(-TS / config.supervisor.force_mean_filter_s)
    allowed = 6 * math.sqrt(2) * SIGMA * math.sqrt((1 - a) / (1 + a)) + 0.05 * 0.2
    expected = math.ceil(math.log(1 - allowed / 0.12) / math.log(a)) - 1
    assert first == expected
    s[STATE.second_valid] = 0.0  # a second channel that stops answering disagrees
    assert sup.screen_second_force(p, s) & ALARM.force_disagree
    p, s = after_self_test(config)  # not fitted: never checked
    s[STATE.second_valid] = 0.0
    assert sup.screen_second_force(p, s) == 0


def test_the_travel_bounds_follow_the_envelope(config) -> None:
    """Approach: gap 1.5 mm + 2 x 2 mm of head peak-to-peak + 0.1 mm margin = 5.6 mm. In
    contact: 4 mm + the force limit on the softest membrane (0.5 N / (0.5 x 1.888 N/mm) =
    0.53 mm) + 0.1 mm."""
    p, s = after_self_test(config)
    assert p[PARAMS.approach_travel] == pytest.approx(5.6)
    softest = 0.5 * config.membrane.nominal_dc_stiffness_n_per_mm
    assert p[PARAMS.contact_travel] == pytest.approx(4.0 + 0.5 / softest + 0.1)
    s[STATE.position] = -3.0
    assert sup.watch_travel(p, s, 1) == 0  # anchors
    s[STATE.position] = -3.0 + 5.6 - 1e-9
    assert sup.watch_travel(p, s, 1) == 0
    s[STATE.position] = -3.0 + 5.6 + 1e-6
    assert sup.watch_travel(p, s, 1) == ALARM.travel_limit
    assert sup.watch_travel(p, s, 2) == 0  # the touch re-anchors
    s[STATE.position] -= 10.0  # backing away is never bounded
    assert sup.watch_travel(p, s, 2) == 0
    assert ALARM.travel_limit & sup.FORCE_UNKNOWN  # beyond it the force reading is wrong
