"""The success-rate study: its cases, the best and recommended modes, and tiny runs."""

from __future__ import annotations

import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.experiments.success import (
    STARTLE_CASE,
    CaseResult,
    best_modes,
    default_cases,
    recommended_mode,
    select_cases,
    study_document,
    study_markdown,
    success_study,
)
from headmotion.statistics import wilson


def row(case: str, mode: str, successes: int, runs: int = 50) -> CaseResult:
    low, high = wilson(successes, runs)
    return CaseResult(case, mode, runs, successes, low, high, {}, 0.1)


def test_default_cases_cover_the_paper_beyond_and_physiology() -> None:
    names = [name for name, _ in default_cases(load_config())]
    assert names == [
        "sine-0.05Hz-0.5mm",
        "sine-0.05Hz-1.0mm",
        "sine-0.1Hz-0.5mm",
        "sine-0.1Hz-1.0mm",
        "sine-0.2Hz-0.5mm",
        "sine-0.2Hz-1.0mm",
        "sine-0.3Hz-1.0mm",
        "sine-0.3Hz-2.0mm",
        "sine-0.4Hz-1.0mm",
        "sine-0.5Hz-1.0mm",
        "sine-0.5Hz-2.0mm",
        "physio:calm",
        "physio:deep",
        "physio:swallow",
        STARTLE_CASE,
    ]


def test_select_cases_keeps_the_order_asked_and_adds_specs(tmp_path) -> None:
    config = load_config()
    record = tmp_path / "head.csv"
    record.write_text("time_s,displacement_mm\n0,0\n1,0.2\n2,0\n")
    cases = select_cases(config, ["startle", "physio:deep"], ["sine:0.25:1.5", str(record)])
    assert [name for name, _ in cases] == ["startle", "physio:deep", "sine:0.25:1.5", str(record)]
    assert select_cases(config, [], ["sine:0.25:1.5"])[0][0] == "sine:0.25:1.5"
    with pytest.raises(UserError, match=r"--cases 'sine-9Hz': unknown case \(allowed: sine-0"):
        select_cases(config, ["sine-9Hz"])


def test_best_mode_by_success_then_by_the_wilson_lower_bound() -> None:
    results = [
        row("a", "force", 40),
        row("a", "force+dob", 49),
        row("a", "force+dob3", 48),
        # equal rates: the lower bound decides, and it is higher for more runs
        row("b", "force", 10, runs=20),
        row("b", "force+dob", 25, runs=50),
        row("b", "force+dob3", 5, runs=10),
    ]
    assert wilson(25, 50)[0] > wilson(10, 20)[0] > wilson(5, 10)[0]
    assert best_modes(results) == {"a": "force+dob", "b": "force+dob"}


def test_recommended_mode_is_never_below_force_dob_beyond_its_interval() -> None:
    # force+dob3 has the most successes but falls below force+dob's interval in case b
    low_b = wilson(45, 50)[0]  # 0.786
    assert 39 / 50 < low_b < 40 / 50
    results = [
        row("a", "force+dob", 20),
        row("a", "force+dob3", 50),
        row("a", "force+dob3+lead", 30),
        row("b", "force+dob", 45),
        row("b", "force+dob3", 39),
        row("b", "force+dob3+lead", 40),
    ]
    assert recommended_mode(results) == "force+dob3+lead"
    assert recommended_mode([r for r in results if r.mode != "force+dob"]) is None
    # a mode that is not robustly stable is never recommended
    unstable = {"force+dob": True, "force+dob3": True, "force+dob3+lead": False}
    assert recommended_mode(results, unstable) == "force+dob"
    document = study_document(results, 50, 1)
    assert document["best_mode"] == {"a": "force+dob3", "b": "force+dob"}
    assert document["recommended_mode"] == "force+dob3+lead"
    assert document["modes"] == ["force+dob", "force+dob3", "force+dob3+lead"]


def test_a_tiny_study_runs_every_case_and_mode_asked() -> None:
    config = load_config()
    cases = select_cases(config, ["sine-0.05Hz-0.5mm", STARTLE_CASE])
    modes = (Mode.FORCE, Mode.FORCE_DOB)
    results = success_study(config, runs=2, seed=3, modes=modes, cases=cases)
    assert [(r.case, r.mode) for r in results] == [
        ("sine-0.05Hz-0.5mm", "force"),
        ("sine-0.05Hz-0.5mm", "force+dob"),
        (STARTLE_CASE, "force"),
        (STARTLE_CASE, "force+dob"),
    ]
    gentle = results[1]
    assert gentle.successes == 2
    # a case's runs are its own: the same alone as beside another case
    alone = success_study(config, runs=2, seed=3, modes=modes[1:], cases=cases[:1])
    assert alone[0] == gentle
    table = study_markdown(results)
    assert table.count("\n") == 2 + 2
