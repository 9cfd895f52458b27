"""Shared fixtures: the two presets and one run of the paper's experiment per session."""

from __future__ import annotations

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
