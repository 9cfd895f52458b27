"""The fault campaign: reproducible draws, the summary the issue names, and safety."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import FAULT_KINDS, load_config
from headmotion.errors import UserError
from headmotion.experiments.faults import (
    HARDWARE_MEASURE,
    NOMINAL_KINDS,
    detection_threshold,
    draw_fault,
    noise_threshold,
    parse_measures,
    run_campaign,
)
from headmotion.procedure.supervisor import variance_limit

# whole campaigns: one worker, and room for a cold compile at load 10+ on 2 cores (the
# fixtures timed out at 600 s there)
pytestmark = [pytest.mark.xdist_group("campaigns"), pytest.mark.timeout(1500)]


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def campaign(config):
    return run_campaign(config, 60, seed=5, envelope="nominal")


def test_summary_has_the_issue_keys(campaign) -> None:
    summary = campaign.summary()
    assert {"runs", "breaches", "non_finite_commands", "undetected", "wall_s", "by_kind"} <= set(
        summary
    )
    assert summary["runs"] == 60
    for kind, row in summary["by_kind"].items():
        assert kind in FAULT_KINDS
        assert {"runs", "latency_samples", "outcomes", "max_true_force_n"} <= set(row)
        assert {"median", "max"} == set(row["latency_samples"])
    assert sum(row["runs"] for row in summary["by_kind"].values()) == 60


def test_a_small_campaign_is_safe(campaign) -> None:
    summary = campaign.summary()
    assert summary["breaches"] == 0
    assert summary["non_finite_commands"] == 0 and summary["out_of_range_commands"] == 0
    assert summary["undetected"] == 0
    assert summary["baseline_successes"] == 60


def test_the_same_seed_gives_the_same_campaign(config, campaign) -> None:
    again = run_campaign(config, 60, seed=5, envelope="nominal")
    rows, other = campaign.rows(), again.rows()
    for key in rows:
        assert rows[key] == other[key], key


def test_rows_are_one_per_run(campaign) -> None:
    rows = campaign.rows()
    assert all(len(values) == 60 for values in rows.values())
    assert set(rows["kind"]) <= set(NOMINAL_KINDS)


@pytest.fixture(scope="module")
def full(config):
    return run_campaign(config, 24, seed=3, measures=("second-sensor", "breakaway"))


def test_the_full_envelope_reports_the_issue_16_keys(full) -> None:
    summary = full.summary()
    assert summary["envelope"] == "full" and summary["with"] == ["second-sensor", "breakaway"]
    assert summary["runs"] == 24 and summary["faults"] >= 24
    keys = {"runs", "breaches", "undetected", "max_true_force_n", "latency_ms_p50"}
    for kind, row in summary["by_kind"].items():
        assert keys | {"latency_ms_p99"} <= set(row), kind
        if row["latency_ms_p50"] is not None:  # 1 ms a sample
            assert row["latency_ms_p50"] <= row["latency_ms_p99"]
        if HARDWARE_MEASURE.get(kind):
            assert row["without_measure"]["runs"] == row["runs"]


def test_the_full_envelope_draws_conditions_and_pairs(full) -> None:
    rows = full.rows()
    assert len(set(rows["conditions"])) > 12  # head motion, stiffness and noise per run
    assert any(" " in label for label in rows["faults"])  # a pair
    assert set(rows["measures"]) == {"as fitted", "none"}


def test_measures_are_parsed_with_one_line_errors() -> None:
    assert parse_measures("second-sensor") == ("second-sensor",)
    assert parse_measures(None) == ()
    assert parse_measures("breakaway, second-sensor") == ("second-sensor", "breakaway")
    with pytest.raises(UserError, match="unknown measure 'airbag'"):
        parse_measures("second-sensor,airbag")


def test_startles_are_drawn_within_the_stage_s_reach(config) -> None:
    rng = np.random.default_rng(0)
    top = config.faults.startle_speed_fraction * config.stage.top_speed_mm_s
    for _ in range(300):
        fault = draw_fault(config, rng, "startle", (3.0, 4.0))
        assert 3.0 <= fault.time_s < 4.0
        assert 0.5 <= abs(fault.magnitude) <= 3.0
        assert math.pi * abs(fault.magnitude) / (2 * fault.rise_s) <= top + 1e-9
        assert 0.1 <= fault.rise_s <= 0.3


def test_counts_are_whole_samples(config) -> None:
    rng = np.random.default_rng(1)
    for kind in ("nan", "inf", "dropout"):
        fault = draw_fault(config, rng, kind, (1.0, 2.0))
        assert abs(fault.magnitude) == round(abs(fault.magnitude)) >= 1


def test_detection_thresholds_follow_from_the_noise(config) -> None:
    # closed form: 8 sigmas of the one-step innovation, sqrt(6) sigma, sigma = 1 mN with its
    # 0.1 mN quantisation
    sigma = math.sqrt(0.001**2 + 0.0001**2 / 12)
    assert detection_threshold(config, "spike") == pytest.approx(8 * math.sqrt(6) * sigma)
    assert detection_threshold(config, "encoder-jump") == config.supervisor.encoder_jump_mm
    assert detection_threshold(config, "nan") == 0.0
    noisier = config.model_copy(
        update={"force_sensor": config.force_sensor.model_copy(update={"noise_std_n": 0.002})}
    )
    assert detection_threshold(noisier, "spike") > 1.9 * detection_threshold(config, "spike")


def test_the_noise_threshold_is_seen_in_one_window_by_monte_carlo(config) -> None:
    """The closed-form moments against 20000 simulated windows of capped squares."""
    window = config.supervisor.variance_window_samples
    bound = variance_limit(window, config.supervisor.variance_sigmas, 200)
    cap = config.supervisor.innovation_repair_sigmas**2
    rng = np.random.default_rng(0)
    draws = rng.standard_normal((20000, window))

    def seen(factor: float) -> float:
        return float((np.minimum((factor * draws) ** 2, cap).sum(axis=1) > bound).mean())

    factor = noise_threshold(config)
    assert 1.5 < factor < 2.5
    assert seen(factor) > 0.995  # three standard deviations above the bound: 99.87 %
    assert seen(1.0) < 1e-3 and seen(0.9 * factor) < seen(factor)
