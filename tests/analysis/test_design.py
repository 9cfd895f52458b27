"""Design checks against python-control on systems built here, independently of LoopModels."""

from __future__ import annotations

import itertools
import math

import control as ct
import numpy as np
import pytest
import scipy.signal

from headmotion.analysis.design import (
    Margins,
    design_summary,
    propose_q_filter,
    tracking_band_hz,
    white_noise_gain,
)
from headmotion.analysis.loops import LoopModels
from headmotion.config import Config, with_overrides
from headmotion.control.dob import DisturbanceObserver, QFilter
from tests.reference import independent_blocks, loop_opened_at_reference


@pytest.mark.parametrize("preset_config", ["paper_config", "ideal_config"])
def test_margins_and_bandwidth_match_python_control(preset_config: str, request) -> None:
    config: Config = request.getfixturevalue(preset_config)
    summary = design_summary(config)
    blocks = independent_blocks(config)
    gm, pm, _, _, wgc, _ = ct.stability_margins(blocks["open_inner"])
    inner = summary["inner_loop"]
    assert inner["crossover_hz"] == pytest.approx(wgc / (2 * np.pi), rel=1e-6)
    assert inner["phase_margin_deg"] == pytest.approx(pm, rel=1e-6)
    assert inner["gain_margin_db"] is None and math.isinf(gm)
    bandwidth = ct.bandwidth(ct.feedback(blocks["open_inner"], 1)) / (2 * np.pi)
    assert inner["bandwidth_hz"] == pytest.approx(bandwidth, rel=1e-6)
    assert summary["f_gmc_hz"] == inner["bandwidth_hz"]
    for mode, with_dob in (("force", False), ("force+dob", True)):
        loop = loop_opened_at_reference(blocks, with_dob)
        _, pm, _, _, wgc, _ = ct.stability_margins(loop)
        outer = summary["outer_loop"][mode]
        assert outer["crossover_hz"] == pytest.approx(wgc / (2 * np.pi), rel=1e-5)
        assert outer["phase_margin_deg"] == pytest.approx(pm, rel=1e-5)
        poles = ct.poles(ct.feedback(loop, 1))
        assert outer["stable"] == bool(np.all(poles.real < 0))


def test_remarks_pass_by_default(paper_config) -> None:
    summary = design_summary(paper_config)
    assert summary["remark1"]["pass"] and summary["remark2"]["pass"]
    assert summary["remark1"]["ratio"] == pytest.approx(QFilter(4.0, 0.707).cutoff_hz() / 0.1)


@pytest.mark.parametrize(
    ("fn", "remark"), [(0.05, "remark1"), (0.09, "remark1"), (30.0, "remark2"), (60.0, "remark2")]
)
def test_remarks_fail_outside_their_band(paper_config, fn: float, remark: str) -> None:
    summary = design_summary(with_overrides(paper_config, {"dob": {"natural_frequency_hz": fn}}))
    assert not summary[remark]["pass"]
    other = "remark2" if remark == "remark1" else "remark1"
    assert summary[other]["pass"]


def test_tracking_band_edge(paper_config) -> None:
    models = LoopModels.from_config(paper_config)
    band = tracking_band_hz(models, 0.1, np.logspace(-2, 2, 200))
    gm = ct.feedback(independent_blocks(paper_config)["open_inner"], 1)
    assert abs(1 - gm(2j * np.pi * band)) == pytest.approx(0.1, rel=1e-6)


def test_white_noise_gain_is_impulse_energy(paper_config) -> None:
    discrete = DisturbanceObserver.from_config(paper_config).q_inverse_discrete()
    _, (impulse,) = scipy.signal.dimpulse(
        (
            discrete.A,
            discrete.B.reshape(-1, 1),
            discrete.C.reshape(1, -1),
            [[discrete.D]],
            discrete.dt,
        ),
        n=20000,
    )
    assert white_noise_gain(discrete) == pytest.approx(math.sqrt(np.sum(impulse**2)), rel=1e-6)


def test_q_filter_proposal_meets_both_remarks_and_the_target(paper_config) -> None:
    result = propose_q_filter(paper_config, 0.1)
    chosen = result["proposal"]
    q_filter = ct.tf(
        [1],
        [
            1 / (2 * np.pi * chosen["fn_hz"]) ** 2,
            1 / (chosen["q"] * 2 * np.pi * chosen["fn_hz"]),
            1,
        ],
    )
    assert abs(1 - q_filter(2j * np.pi * 0.1)) <= paper_config.design.estimation_error_target
    cutoff = ct.bandwidth(q_filter, dbdrop=20 * np.log10(np.sqrt(0.5))) / (2 * np.pi)
    assert 0.1 < cutoff < result["f_gmc_hz"]
    feasible = [c for c in result["candidates"] if c["feasible"]]
    assert chosen["noise_gain_mm_per_n"] == min(c["noise_gain_mm_per_n"] for c in feasible)
    # the trade-off: a lower f_n at the same q has less noise and more lag
    same_q = sorted(
        (c for c in result["candidates"] if c["q"] == chosen["q"]), key=lambda c: c["fn_hz"]
    )
    assert all(
        a["noise_gain_mm_per_n"] < b["noise_gain_mm_per_n"] for a, b in itertools.pairwise(same_q)
    )
    assert all(a["estimation_error"] > b["estimation_error"] for a, b in itertools.pairwise(same_q))


def test_no_q_filter_for_a_disturbance_as_fast_as_the_inner_loop(paper_config) -> None:
    assert propose_q_filter(paper_config, 20.0)["proposal"] is None


def test_margins_of_a_textbook_loop() -> None:
    # K/(s (s + 1)^2) with K = 0.5: gain margin 2 (6.02 dB) at 1 rad/s
    margins = Margins.of(ct.tf([0.5], [1, 2, 1, 0]))
    assert margins.gain_margin_db == pytest.approx(20 * np.log10(4.0), rel=1e-6)
    assert margins.phase_crossover_hz == pytest.approx(1 / (2 * np.pi), rel=1e-6)
