"""The dashboard in its own process on loopback, and headless Chromium (Debian's) to drive it.

Screenshots are test artifacts: they go to ``test-artifacts/dashboard/`` at the top of the
repository (git-ignored by a ``.gitignore`` the fixture writes there), or to
``$HEADMOTION_TEST_ARTIFACTS``. The tests never write into docs/: docs/img/dashboard-*.png are
copies made by hand (``cp test-artifacts/dashboard/dashboard-*.png docs/img/``).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from headmotion.dashboard.browser import CHROMIUM, launch_chromium

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("HEADMOTION_TEST_ARTIFACTS", ROOT / "test-artifacts" / "dashboard"))
START_TIMEOUT_S = 180.0  # the first start may compile the simulator
PAGE_TIMEOUT_MS = 30_000
UPDATE_TIMEOUT_MS = 15_000  # a change's update; the benchmark, not a test, measures its speed


def free_tcp_port() -> int:
    """A loopback TCP port nothing listens on (bound, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


class DashboardProcess:
    """``headmotion dashboard --port 0 --no-show ...`` and the URL it printed."""

    def __init__(self, args: list[str]) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "headmotion", "dashboard", "--port", "0", "--no-show", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.events: list[dict[str, Any]] = []
        self.stderr: list[str] = []
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()
        give_up = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < give_up and not self.events and self.process.poll() is None:
            time.sleep(0.05)
        if not self.events:
            self.stop()
            raise AssertionError(f"dashboard did not start: {''.join(self.stderr)[-2000:]}")
        self.url = str(self.events[0]["url"])

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr.append(line)

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.terminate()
        try:
            return self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


TAB_READY = {"Tune": ".hm-margins-table", "Monitor": ".hm-link", "Results": ".hm-results-message"}
"""An element each tab shows once the browser has it (the tabs are sent when chosen)."""


def open_tab(page: Any, name: str) -> None:
    """Choose a tab, and wait until its content is in the page."""
    page.locator(".bk-tab", has_text=name).click()
    page.wait_for_selector(TAB_READY[name], state="attached")


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    ignore = ARTIFACTS.parent / ".gitignore"
    if ARTIFACTS.parent == ROOT / "test-artifacts" and not ignore.exists():
        ignore.write_text("# test artifacts (screenshots), kept out of git\n*\n")
    return ARTIFACTS


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """Debian's Chromium, headless, through Playwright (no browser download)."""
    if not CHROMIUM.exists():
        if os.environ.get("HEADMOTION_REQUIRE_CHROMIUM") or os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: .ci/run installs Debian's chromium")
        pytest.skip(f"{CHROMIUM} is missing: apt-get install chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture(scope="session")
def telemetry_port() -> int:
    """The port the session's dashboard is attached to, for the run the monitor test starts."""
    return free_tcp_port()


def write_sample_outputs(root: Path) -> None:
    """A reproduce folder and a faults folder shaped as those commands write them (small, for
    the tests of the file side)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow as pa
    import pyarrow.parquet as pq

    reproduce = root / "reproduce-out"
    reproduce.mkdir(parents=True)
    (reproduce / "tables.json").write_text(json.dumps({"table1": {"0.1 Hz, 1 mm": 25.6}}))
    (reproduce / "tables.csv").write_text("case,simulated,paper\n0.1 Hz 1 mm,25.6,27.0\n")
    (reproduce / "report.md").write_text("# Report\n\nThe DOB cuts the force error.\n")
    figure, axes = plt.subplots(figsize=(3, 2))
    axes.plot([0, 1], [0, 1])
    figure.savefig(reproduce / "fig5.png")
    plt.close(figure)
    faults = root / "faults-out"
    faults.mkdir()
    pq.write_table(
        pa.table({"kind": ["nan", "stall"], "detected": [True, True]}), faults / "runs.parquet"
    )
    (faults / "summary.json").write_text(json.dumps({"runs": 2, "breaches": 0}))


SWEEP_SPEC = """
[sweep]
samples = 1
seed = 1

[fixed]
"experiment.duration_s" = 2.0
"experiment.window_start_s" = 0.5
head_motion = "sine:0.1:1"

[grid]
mode = ["force", "force+dob"]
"membrane.stiffness_ratio" = [0.5, 2.0]
"""
"""Four 2-s scenarios."""
OUTPUT_COMMANDS = (
    ["reproduce", "--out", "reproduce-out"],
    [
        "compare",
        "--mode",
        "force",
        "--case",
        "sine:0.1:1",
        "--no-procedures",
        "--out",
        "compare-out",
    ],
    ["faults", "--runs", "8", "--out", "faults-out"],
    ["sweep", "spec.toml", "--out", "sweep-out"],
)
"""Small runs of the commands whose outputs the Results tab browses."""
RUN_COMMANDS = """
import sys
from headmotion.cli import main
for argv in {commands!r}:
    try:
        main(argv)
    except SystemExit as exc:
        if exc.code:
            sys.exit(f"headmotion {{' '.join(argv)}}: exit {{exc.code}}")
"""
OUTPUTS_TIMEOUT_S = 900.0  # with a cold numba cache they compile every kernel, on shared cores


class CommandOutputs:
    """The real outputs of reproduce, compare, faults and sweep in ``root``, written by one
    process in the background while the other tests run."""

    def __init__(self, root: Path) -> None:
        self.root = root
        (root / "spec.toml").write_text(SWEEP_SPEC)
        self.process = subprocess.Popen(
            [sys.executable, "-c", RUN_COMMANDS.format(commands=list(OUTPUT_COMMANDS))],
            cwd=root,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

    def wait(self) -> Path:
        """Wait for them (bounded); the folder they are in."""
        try:
            _, err = self.process.communicate(timeout=OUTPUTS_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise AssertionError(f"the commands took more than {OUTPUTS_TIMEOUT_S} s") from None
        assert self.process.returncode == 0, err[-2000:]
        return self.root

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


@pytest.fixture(scope="session")
def command_outputs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[CommandOutputs]:
    outputs = CommandOutputs(tmp_path_factory.mktemp("results"))
    try:
        yield outputs
    finally:
        outputs.stop()


@pytest.fixture(scope="session")
def dashboard(command_outputs: CommandOutputs, telemetry_port: int) -> Iterator[DashboardProcess]:
    """One dashboard for the session, attached (ahead of any run) to ``telemetry_port``, its
    Results tab on the folder the commands write into."""
    process = DashboardProcess(
        [
            "--attach",
            f"tcp://127.0.0.1:{telemetry_port}",
            "--results",
            str(command_outputs.root),
        ]
    )
    try:
        yield process
    finally:
        process.stop()


@pytest.fixture
def page(browser: Any, dashboard: DashboardProcess) -> Iterator[Any]:
    """A fresh browser page on the dashboard (a session of its own). The browser holds the
    active tab only (Monitor, as the dashboard is attached): :func:`open_tab` another."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    tab = context.new_page()
    tab.set_default_timeout(PAGE_TIMEOUT_MS)
    tab.goto(dashboard.url)
    tab.wait_for_selector(".bk-tab.bk-active")  # the document has come and is drawn
    try:
        yield tab
    finally:
        context.close()
