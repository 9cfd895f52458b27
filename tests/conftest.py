"""Shared fixtures: the two presets and one run of the paper's experiment per session; the
tests that drive the browser run on one pytest-xdist worker."""

from __future__ import annotations

from pathlib import Path

import pytest

from headmotion.config import Config, load_config
from headmotion.experiments.paper import PaperRun, run_paper_experiment


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config(preset="paper")


@pytest.fixture(scope="session")
def ideal_config() -> Config:
    return load_config(preset="ideal")


@pytest.fixture(scope="session")
def paper_run(paper_config: Config) -> PaperRun:
    return run_paper_experiment(paper_config)


@pytest.fixture(scope="session")
def ideal_run(ideal_config: Config) -> PaperRun:
    return run_paper_experiment(ideal_config)


BROWSER_TESTS = ("dashboard", "test_benchmark_dashboard.py")
"""Under ``tests/``: the tests that start a dashboard and Chromium. They share one session of
both (tests/dashboard/conftest.py), so they go to one xdist worker (``--dist loadgroup``)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    root = Path(__file__).parent
    for item in items:
        relative = Path(item.fspath).relative_to(root).parts
        if relative and relative[0] in BROWSER_TESTS:
            item.add_marker(pytest.mark.xdist_group("browser"))
