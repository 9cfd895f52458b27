"""Shared fixtures: the two presets and one run of the paper's experiment per session; the
tests that drive the browser run on one pytest-xdist worker; on a cold numba cache the big
kernels are compiled once, in parallel, before the tests start (tests/warm_kernels.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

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


WARM_TIMEOUT_S = 900.0
"""The longest the parallel compilation may take before the tests start anyway (measured:
2-3 min cold on 2 loaded cores)."""


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist starts its workers
def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the cold kernel groups in parallel before a run of the whole suite (in
    pytest-xdist's controller, or in a run without it); the workers then find them in the
    cache. A run of chosen tests compiles only what they call, as they call it."""
    config = session.config
    whole_suite = config.args_source == pytest.Config.ArgsSource.TESTPATHS
    if hasattr(config, "workerinput") or config.option.collectonly or not whole_suite:
        return
    from tests.warm_kernels import cold_groups

    groups = cold_groups()
    if not groups:
        return
    root = Path(__file__).resolve().parents[1]
    say = _say(config)
    say(
        f"compiling the kernels for a cold numba cache ({', '.join(groups)}, in parallel; "
        "first run only)..."
    )
    started = time.monotonic()
    processes = [
        subprocess.Popen(
            [sys.executable, "-m", "tests.warm_kernels", group],
            cwd=root,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for group in groups
    ]
    try:
        for process in processes:
            try:
                process.wait(timeout=max(WARM_TIMEOUT_S - (time.monotonic() - started), 1.0))
            except subprocess.TimeoutExpired:
                pass  # the tests compile what is left
    finally:  # timed out, or interrupted: no compiler left running
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait()
    say(f"compiled in {time.monotonic() - started:.0f} s")


def _say(config: pytest.Config) -> Any:
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        return reporter.write_line
    return lambda line: print(line, file=sys.stderr, flush=True)
