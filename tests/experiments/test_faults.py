"""The fault campaign: reproducible draws, the summary the issue names, and safety."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import FAULT_KINDS, load_config
from headmotion.experiments.faults import draw_fault, run_campaign


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def campaign(config):
    return run_campaign(config, 60, seed=5)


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
    again = run_campaign(config, 60, seed=5)
    rows, other = campaign.rows(), again.rows()
    for key in rows:
        assert rows[key] == other[key], key


def test_rows_are_one_per_run(campaign) -> None:
    rows = campaign.rows()
    assert all(len(values) == 60 for values in rows.values())
    assert set(rows["kind"]) <= set(FAULT_KINDS)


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
