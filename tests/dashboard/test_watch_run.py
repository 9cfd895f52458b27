"""The Monitor tab against a real run: ``device-sim --lockstep`` and ``run --lockstep
--hold-force`` on loopback, the dashboard attached to the run's telemetry; Abort sends RETRACT
and the run's event log has it; SIGINT then ends the run as its duration would.

Every wait is bounded. The run is in lock-step, so it neither depends on the host keeping 1 ms
deadlines nor ends early when a shared 2-core machine runs Chromium beside it: the test is about
the dashboard. Its duration is the device's time, far longer than the test needs; the test ends
it with SIGINT.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from headmotion.runtime.logs import read_events
from tests.dashboard.conftest import UPDATE_TIMEOUT_MS, free_tcp_port
from tests.runtime.conftest import DeviceSimProcess, write_config

# lock-step: the device waits this long for a command before it takes the run for gone
PATIENT = """
[runtime]
silence_timeout_s = 30.0
answer_timeout_s = 30.0
"""
DURATION_S = 3600.0  # of the device's time: the test ends the run first, with SIGINT
RUN_START_TIMEOUT_S = 300.0  # the first run may compile the controller on a cold cache
WAIT_S = 60.0  # for the dashboard to show what the run did (the benchmark measures how fast)
END_TIMEOUT_S = 120.0  # for the run to end after SIGINT (a few s of device time to retract)


def live(page: Any) -> dict[str, str]:
    text = page.locator(".hm-live-table").inner_text()
    return dict(line.split("\t", 1) for line in text.splitlines() if "\t" in line)


def wait_live(
    page: Any, check: Any, timeout_s: float, what: str, run: Any = None
) -> dict[str, str]:
    give_up = time.monotonic() + timeout_s
    values: dict[str, str] = {}
    while time.monotonic() < give_up:
        if page.locator(".hm-live-table").count():
            values = live(page)
            if check(values):
                return values
        if run is not None and run.poll() is not None:
            raise AssertionError(f"{what}: the run ended first: {run.stderr.read()[-2000:]}")
        page.wait_for_timeout(100)
    raise AssertionError(f"{what}: not seen in {timeout_s} s; last values {values}")


def run_command(sim: DeviceSimProcess, config: Path, log: Path, telemetry_port: int) -> list[str]:
    return [
        sys.executable,
        "-m",
        "headmotion",
        "run",
        "--device",
        sim.url,
        "--hold-force",
        "--duration",
        str(DURATION_S),
        "--log",
        str(log),
        "--lockstep",
        "--config",
        str(config),
        "--telemetry",
        f"tcp://127.0.0.1:{telemetry_port}",
        "--commands",
        f"tcp://127.0.0.1:{free_tcp_port()}",
        "--json",
    ]


def test_watch_a_run_and_abort_it(
    page, telemetry_port: int, tmp_path: Path, artifacts: Path, command_outputs
) -> None:
    command_outputs.wait()  # the other tests' commands are done: the run has the cores
    config = write_config(tmp_path / "patient.toml", PATIENT)
    page.locator(".bk-tab", has_text="Monitor").click()
    log = tmp_path / "run"
    sim: DeviceSimProcess | None = None
    run: subprocess.Popen[str] | None = None
    try:
        sim = DeviceSimProcess(["--lockstep", "--config", str(config)])
        run = subprocess.Popen(
            run_command(sim, config, log, telemetry_port),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # the dashboard was started with --attach to this port before the run existed
        first = wait_live(page, lambda v: "t (device)" in v, RUN_START_TIMEOUT_S, "telemetry", run)
        touched = wait_live(
            page, lambda v: v["procedure"] == "SETTLE", WAIT_S, "the touch (state SETTLE)", run
        )
        later = wait_live(
            page,
            lambda v: (
                v["t (device)"] != touched["t (device)"] and v["force F"] != touched["force F"]
            ),
            WAIT_S,
            "live values changing",
        )
        assert later["supervisor"] == "ARMED" and first["t (device)"] != later["t (device)"]
        assert (
            page.evaluate(
                "() => window.Bokeh.documents[0].get_model_by_name('hm-live-source').data.t.length"
            )
            > 10
        )
        assert "live" in page.locator(".hm-link div").first.inner_text()
        page.screenshot(path=artifacts / "dashboard-monitor.png", full_page=False)
        # Abort: the command channel is the one the run announced in its telemetry
        page.locator(".hm-abort button").first.click()
        page.wait_for_selector(".hm-reply", state="visible", timeout=UPDATE_TIMEOUT_MS)
        assert "RETRACT sent" in page.locator(".hm-reply div").first.inner_text()
        retracting = wait_live(page, lambda v: v["supervisor"] == "RETRACT", WAIT_S, "RETRACT")
        assert "operator" in retracting["alarms seen"]
        page.screenshot(path=artifacts / "dashboard-monitor-abort.png", full_page=False)
        run.send_signal(signal.SIGINT)  # the end of the run, as its duration would end it
        out, err = run.communicate(timeout=END_TIMEOUT_S)
    finally:
        if run is not None and run.poll() is None:
            run.kill()
            run.wait()
        if sim is not None:
            sim.stop()
    assert run.returncode == 0, err
    summary = json.loads(out)
    assert summary["final_state"] == "RETRACT"
    _, events, _ = read_events(log)
    kinds = [(kind, state, alarm) for _, kind, state, alarm, _ in events]
    commands = [e for e in events if e[1] == "command"]
    assert [e[2] for e in commands] == ["RETRACT"], commands  # exactly one request came in
    asked = commands[0][0]
    retract = next(e for e in events if e[1] == "state" and e[2] == "RETRACT")
    operator = next(e for e in events if e[1] == "alarm" and "operator" in e[3].split(","))
    # the supervisor retracted on the operator's request, well before the run's own end
    assert asked <= retract[0] <= asked + 0.5 and operator[0] == retract[0], kinds
    assert retract[0] < DURATION_S - 1.0
    assert ("run", "end", "") in kinds
