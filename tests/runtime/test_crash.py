"""``kill -9`` of the runtime with the tube in contact: the device retracts by itself, the logs
hold; and the device's real-time watchdog against a controller that goes silent.

The kill runs in lock-step (``run --lockstep`` against ``device-sim --lockstep``), so the run
reaches the contact whatever the host's load; the device's watchdog is then the controller's
silence for ``runtime.silence_timeout_s``, after which the rig retracts on its own clock. The
real-time watchdog (``runtime.watchdog_ms``) has its own test, against a scripted controller.
Every criterion holds on a loaded host: a watchdog trips no earlier than its time (how soon
after depends on the host's scheduling, so it is not asserted), and the retract is judged in
the rig's own periods, not in wall time.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from headmotion.config import load_config
from headmotion.runtime.device import UdpDevice
from headmotion.runtime.logs import read_events, read_samples
from tests.runtime.conftest import write_config

IN_CONTACT = {"SETTLE", "MYRINGOTOMY", "INSERTION_DWELL", "INSERTION", "RELEASE"}
SILENCE_S = 2.0  # lock-step: the runtime may stall this long before the device takes it for gone
CRASH_CONFIG = f"""
[runtime]
silence_timeout_s = {SILENCE_S}
answer_timeout_s = 30.0
"""
WATCHDOG_MS = 2000.0  # real time: the scripted controller's five commands come well within it
WATCHDOG_CONFIG = f"""
[runtime]
watchdog_ms = {WATCHDOG_MS}
"""
WAIT_S = 60.0  # the longest any step is waited for, however loaded the host
START_S = 300.0  # the first run may compile the controller on a cold numba cache


def events_so_far(log: Path) -> list[tuple]:
    path = log / "events.sqlite"
    if not path.exists():
        return []
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.05) as db:
            return db.execute("SELECT id, kind, state, alarm FROM events ORDER BY id").fetchall()
    except sqlite3.Error:
        return []


def test_kill_9_with_the_tube_in_contact(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "crash.toml", CRASH_CONFIG)
    config = load_config(path=config_file)
    runtime = config.runtime
    log = tmp_path / "run"
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        controller = subprocess.Popen(
            [
                *(sys.executable, "-m", "headmotion", "run", "--lockstep", "--device", sim.url),
                *("--hold-force", "--duration", "3600"),  # in contact until it is killed
                *("--config", str(config_file), "--log", str(log), "--json"),
                *("--no-telemetry", "--no-commands"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            give_up = time.monotonic() + START_S
            states: set[str] = set()
            while time.monotonic() < give_up and controller.poll() is None:
                before = events_so_far(log)
                states = {row[2] for row in before if row[1] == "state"}
                if states & IN_CONTACT or states & {"HOLD", "RETRACT", "DISABLE"}:
                    break  # in contact, or stopped (then the assertion below says so)
                time.sleep(0.02)
            assert controller.poll() is None, controller.stderr.read()  # type: ignore[union-attr]
            assert states & IN_CONTACT, before  # the drive is engaged, the tube in contact
            # the time series has been flushed with the tube in contact
            flush_by = time.monotonic() + WAIT_S
            while time.monotonic() < flush_by and not read_events(log)[2]:
                time.sleep(0.02)
            before = events_so_far(log)
            assert not any(event["event"] == "watchdog" for event in sim.events)
            os.kill(controller.pid, signal.SIGKILL)
            controller.wait()
        finally:
            if controller.poll() is None:
                controller.kill()
        trip = sim.wait_for("watchdog", WAIT_S)
        retracted = sim.wait_for("retracted", WAIT_S)
        summary = sim.stop()
    # the device: silent controller, trip no earlier than the silence allowed, then the
    # retract by its distance, at the stage's speed in the rig's periods (how soon after the
    # silence it trips depends on the host's scheduling: not asserted)
    assert trip["since_command_ms"] >= SILENCE_S * 1e3
    assert retracted["position_mm"] <= trip["position_mm"] - runtime.watchdog_retract_mm
    ts = config.simulation.control_period_s
    assert runtime.watchdog_retract_mm / (retracted["periods_since_trip"] * ts) > 2.0  # mm/s
    assert summary["watchdog_tripped"] and summary["retracted"]
    # the event log is intact and holds everything committed before the kill
    with sqlite3.connect(log / "events.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        after = db.execute("SELECT id, kind, state, alarm FROM events ORDER BY id").fetchall()
    assert after[: len(before)] == before and len(before) >= 3
    run, _, flushes = read_events(log)
    assert run["config_sha256"] and json.loads(run["versions"])["headmotion"]
    # the writer process outlived the loop's: it closed the time series whole, with every
    # row the ring held (at least up to the last flush before the kill), and said so
    closed_by = time.monotonic() + WAIT_S
    while time.monotonic() < closed_by and not read_samples(log / "timeseries.mcap").complete:
        time.sleep(0.05)
    recovered = read_samples(log / "timeseries.mcap")
    assert recovered.complete
    assert flushes and len(recovered.rows) >= flushes[-1][0] > 0
    _, events, _ = read_events(log)
    assert [event[2] for event in events if event[1] == "run"][-1] == "lost"
    out = tmp_path / "recovered.mcap"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "headmotion",
            "log",
            "recover",
            str(log),
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=START_S,
    )
    report = json.loads(done.stdout)
    assert report["samples"] == len(recovered.rows) and report["complete"]
    again = read_samples(out)
    assert again.complete and len(again.rows) == len(recovered.rows)


def test_the_real_time_watchdog_retracts_a_silent_controllers_drive(
    device_sim, tmp_path: Path
) -> None:
    """A controller enables the drive for a few commands and falls silent: the device trips no
    earlier than ``runtime.watchdog_ms`` after the last, backs away by
    ``runtime.watchdog_retract_mm`` on its own clock."""
    config_file = write_config(tmp_path / "watchdog.toml", WATCHDOG_CONFIG)
    config = load_config(path=config_file)
    runtime = config.runtime
    with device_sim("--config", str(config_file)) as sim:
        link = UdpDevice(("127.0.0.1", sim.port), config.simulation.control_period_s)
        link.open()
        try:
            for seq in range(5):  # enabled, 0 V: the stage stays where it is
                link.write(seq, 0.0, config.cutter.in_tube_mm, True)
                assert link.read(time.monotonic_ns() + round(WAIT_S * 1e9))
            trip = sim.wait_for("watchdog", WAIT_S)  # and silence from here on
            retracted = sim.wait_for("retracted", WAIT_S)
        finally:
            link.close()
        summary = sim.stop()
    assert trip["since_command_ms"] >= WATCHDOG_MS == runtime.watchdog_ms
    assert retracted["position_mm"] <= trip["position_mm"] - runtime.watchdog_retract_mm
    ts = config.simulation.control_period_s
    assert runtime.watchdog_retract_mm / (retracted["periods_since_trip"] * ts) > 2.0  # mm/s
    assert summary["watchdog_tripped"] and summary["retracted"]
