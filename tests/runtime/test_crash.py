"""``kill -9`` of the runtime mid-procedure: the device retracts by itself, the logs hold."""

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
from headmotion.runtime.logs import read_events, read_samples
from tests.runtime.conftest import write_config

IN_CONTACT = {"SETTLE", "MYRINGOTOMY", "INSERTION_DWELL", "INSERTION", "RELEASE"}
# This test is about a crash, not the host's timing: the runtime's supervisor tolerates the
# stalls of a shared machine here, so that the kill comes with the tube in contact.
TOLERANT_TIMING = """
[supervisor]
max_overruns = 1000
max_gap_s = 1.0
max_missing_samples = 50
"""


def events_so_far(log: Path) -> list[tuple]:
    path = log / "events.sqlite"
    if not path.exists():
        return []
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.05) as db:
            return db.execute("SELECT id, kind, state, alarm FROM events ORDER BY id").fetchall()
    except sqlite3.Error:
        return []


def test_kill_9_mid_procedure(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "tolerant.toml", TOLERANT_TIMING)
    runtime = load_config(path=config_file).runtime
    log = tmp_path / "run"
    with device_sim() as sim:
        controller = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "headmotion",
                "run",
                "--device",
                sim.url,
                "--procedure",
                "--config",
                str(config_file),
                "--log",
                str(log),
                "--json",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            give_up = time.monotonic() + 120.0  # the first run may compile
            states: set[str] = set()
            while time.monotonic() < give_up and controller.poll() is None:
                before = events_so_far(log)
                states = {row[2] for row in before if row[1] == "state"}
                if states & IN_CONTACT or states & {"HOLD", "RETRACT", "DISABLE"}:
                    break  # in contact, or stopped (then the assertion below says so)
                time.sleep(0.02)
            assert controller.poll() is None, controller.stderr.read()  # type: ignore[union-attr]
            assert states & IN_CONTACT, states  # the drive is engaged, the tube in contact
            before = events_so_far(log)
            assert not any(event["event"] == "watchdog" for event in sim.events)
            os.kill(controller.pid, signal.SIGKILL)
            controller.wait()
        finally:
            if controller.poll() is None:
                controller.kill()
        trip = sim.wait_for("watchdog", 5.0)
        retracted = sim.wait_for("retracted", 5.0)
        summary = sim.stop()
    # the device's watchdog: it trips after watchdog_ms without a command (the device-sim is an
    # ordinary process: allow one host hiccup), and backs the drive away by the retract distance
    assert runtime.watchdog_ms <= trip["since_command_ms"] <= runtime.watchdog_ms + 30.0
    assert retracted["position_mm"] <= trip["position_mm"] - runtime.watchdog_retract_mm
    retract_speed = runtime.watchdog_retract_mm / (retracted["since_trip_ms"] * 1e-3)
    assert retract_speed > 2.0  # mm/s: away at the stage's speed, not creeping
    assert summary["watchdog_tripped"] and summary["retracted"]
    # the event log is intact and holds everything committed before the kill
    with sqlite3.connect(log / "events.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        after = db.execute("SELECT id, kind, state, alarm FROM events ORDER BY id").fetchall()
    assert after[: len(before)] == before and len(before) >= 3
    run, _, flushes = read_events(log)
    assert run["config_sha256"] and json.loads(run["versions"])["headmotion"]
    # the time series is torn (no footer), and recovery reads at least up to the last flush
    recovered = read_samples(log / "timeseries.mcap")
    assert not recovered.complete
    assert flushes and len(recovered.rows) >= flushes[-1][0] > 0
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
    )
    report = json.loads(done.stdout)
    assert report["samples"] == len(recovered.rows) and not report["complete"]
    again = read_samples(out)
    assert again.complete and len(again.rows) == len(recovered.rows)
