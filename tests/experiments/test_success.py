"""The success-rate study: its cases and one tiny run."""

from __future__ import annotations

from headmotion.config import load_config
from headmotion.experiments.success import (
    STARTLE_CASE,
    study_cases,
    study_markdown,
    success_study,
)


def test_cases_cover_the_paper_and_beyond() -> None:
    names = [name for name, _ in study_cases(load_config())]
    assert names[:6] == [
        "sine-0.05Hz-0.5mm",
        "sine-0.05Hz-1.0mm",
        "sine-0.1Hz-0.5mm",
        "sine-0.1Hz-1.0mm",
        "sine-0.2Hz-0.5mm",
        "sine-0.2Hz-1.0mm",
    ]
    assert "sine-0.3Hz-2.0mm" in names and "sine-0.5Hz-1.0mm" in names


def test_a_tiny_study_runs_every_case_in_both_modes() -> None:
    config = load_config()
    results = success_study(config, runs=2, seed=3)
    cases = {r.case for r in results}
    assert STARTLE_CASE in cases and len(cases) == len(study_cases(config)) + 1
    assert {r.mode for r in results} == {"force", "force+dob"}
    gentle = next(r for r in results if r.case == "sine-0.05Hz-0.5mm" and r.mode == "force+dob")
    assert gentle.successes == 2
    table = study_markdown(results)
    assert table.count("\n") == len(cases) + 2
