"""The run log: strict JSON in indexed chunks that ``@mcap/core`` reads, one transaction per
flush whatever the event rate, missed rows with their own seq and time, and a ``kill -9``
under an alarm storm that loses at most 200 samples of the writer's sample clock.

The MCAP TypeScript reader runs with Debian's ``nodejs`` (``tests/runtime/mcap_reader``;
``.ci/run`` installs its ``@mcap/core`` with npm and sets ``HEADMOTION_REQUIRE_MCAP_JS``, so
there it fails, not skips, when it is missing).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.plant.head import parse_head_motion
from headmotion.runtime.devicesim import ReplayDevice, SimDevice
from headmotion.runtime.logs import N_ROW, ROW, RunLog, read_events, read_samples
from headmotion.runtime.loop import WarmUpRule, run_loop

READER = Path(__file__).parent / "mcap_reader"
WAIT_S = 60.0


def strict(data: bytes) -> dict:
    """A message parsed as strict JSON: NaN or Infinity raise."""

    def refuse(name: str) -> None:
        raise ValueError(f"not JSON: {name}")

    return json.loads(data, parse_constant=refuse)


def closed_log(tmp_path: Path) -> tuple[Path, object, RunLog]:
    config = load_config()
    runtime = config.runtime
    log = RunLog(
        tmp_path, config, runtime.log_ring_samples, runtime.log_flush_s, runtime.log_reserve_bytes
    )
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    result = run_loop(device, config, Mode.FORCE_DOB, True, 3.0, log=log, lockstep=True)
    log.close()
    return tmp_path / "timeseries.mcap", result, log


def test_a_closed_log_is_strict_json_in_indexed_chunks(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path, result, log = closed_log(tmp_path)
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) >= 2  # one per flush
        assert summary.statistics.message_count == log.head == result.samples  # type: ignore[attr-defined]
        messages = [strict(message.data) for _, _, message in reader.iter_messages()]
    assert len(messages) == result.samples  # type: ignore[attr-defined]
    assert all(isinstance(m["fresh"], bool) for m in messages)
    assert [m["seq"] for m in messages] == sorted({m["seq"] for m in messages})


def test_the_typescript_indexed_reader_reads_a_closed_log(tmp_path: Path) -> None:
    if not (READER / "node_modules" / "@mcap" / "core").exists():
        if os.environ.get("HEADMOTION_REQUIRE_MCAP_JS"):
            pytest.fail(f"@mcap/core is not installed: npm install --prefix {READER}")
        pytest.skip(f"@mcap/core is not installed (npm install --prefix {READER})")
    path, result, _ = closed_log(tmp_path)
    done = subprocess.run(
        ["node", str(READER / "read.mjs"), str(path)],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        check=True,
    )
    found = json.loads(done.stdout)
    assert found["messages"] == found["statistics_messages"] == result.samples  # type: ignore[attr-defined]
    assert found["undecodable"] == 0 and found["monotonic"]
    assert found["chunks"] >= 2 and found["channels"] == ["/device"]
    assert found["schemas"] == ["jsonschema"]


def test_an_event_storm_is_one_transaction_per_flush(tmp_path: Path) -> None:
    config = load_config()
    runtime = config.runtime
    log = RunLog(tmp_path, config, runtime.log_ring_samples, 0.05, runtime.log_reserve_bytes)
    statements: list[str] = []
    log._db.set_trace_callback(statements.append)
    row = np.zeros(N_ROW)
    storm = 3_000
    for k in range(storm):  # far faster than any flush: an alarm per sample
        row[ROW.seq], row[ROW.t_s] = k, k * 1e-3
        log.record(row)
        log.event(k * 1e-3, "alarm", "", "force-missing")
    log.close()
    _, events, flushes = read_events(tmp_path)
    assert len(events) == storm  # none dropped: the queue holds them until the next flush
    transactions = sum(1 for s in statements if s.strip().upper().startswith("BEGIN"))
    assert 1 <= transactions <= len(flushes)  # one per flush, not one per event
    assert flushes[-1][0] == storm


def test_missed_rows_keep_their_own_seq_and_time_and_the_run_end_has_its_time(
    tmp_path: Path,
) -> None:
    """A device that falls silent: the rows logged while it is silent count on, in seq and
    in time, with null readings and ``fresh`` false."""
    config = load_config()
    runtime = config.runtime
    ts = config.simulation.control_period_s
    log = RunLog(
        tmp_path, config, runtime.log_ring_samples, runtime.log_flush_s, runtime.log_reserve_bytes
    )
    n = 400
    force = np.random.default_rng(1).normal(0.0, 1e-3, n)  # a live sensor at rest, then silence
    device = ReplayDevice(
        ts,
        np.arange(n) * ts,
        np.zeros(n),
        force,
        np.ones(n),
        np.zeros(n),
        lead=WarmUpRule.from_config(config).window,
    )
    result = run_loop(device, config, Mode.FORCE_DOB, False, None, log=log, realtime=False)
    log.event(result.end_t_s, "run", "end")
    log.close()
    from mcap.reader import make_reader

    with (tmp_path / "timeseries.mcap").open("rb") as handle:
        messages = [strict(m.data) for _, _, m in make_reader(handle).iter_messages()]
    missed = [m for m in messages if not m["fresh"]]
    assert len(missed) == result.missed > 0
    seqs = [int(m["seq"]) for m in messages]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # every period its own seq
    times = np.array([m["t_s"] for m in messages])
    assert np.all(np.diff(times) > 0)  # and its own time
    assert all(m["force_n"] is None and m["position_mm"] is None for m in missed)
    _, events, _ = read_events(tmp_path)
    end = [e for e in events if e[1] == "run" and e[2] == "end"]
    assert end and end[0][0] == pytest.approx(result.end_t_s) and end[0][0] > 0


WRITER = """
import sys, time, os
import numpy as np
from headmotion.config import load_config
from headmotion.runtime.logs import N_ROW, ROW
from headmotion.runtime.writer import WriterProcess

config = load_config()
writer = WriterProcess(config, sys.argv[1])  # the log in a process of its own, as run has it
ring = writer.log
progress = os.open(sys.argv[2], os.O_RDWR | os.O_CREAT)
row = np.zeros(N_ROW)
period = config.simulation.control_period_s
start = time.monotonic()
for k in range(10**7):
    # a sample per period on the producer's own sample clock, and an alarm storm: an event
    # every sample, with a burst of 50 every 100
    row[ROW.seq], row[ROW.t_s], row[ROW.force_n] = k, k * period, float("nan") if k % 7 else 0.0
    ring.record(row)
    ring.event(k * period, "alarm", "", "force-missing")
    if k % 100 == 0:
        for _ in range(50):
            ring.event(k * period, "alarm", "", "storm")
    os.pwrite(progress, k.to_bytes(8, "little"), 0)  # the page cache survives a kill -9
    delay = start + (k + 1) * period - time.monotonic()
    if delay > 0:
        time.sleep(delay)
"""


def test_a_kill_9_under_an_alarm_storm_loses_at_most_200_ms(tmp_path: Path) -> None:
    """10 trials: a process logs a sample per period and an alarm storm (1 500 events a
    second of its sample clock) through the ring to its writer process, as ``run``'s loop
    does, and is killed with SIGKILL at a random time; the writer outlives it and closes the
    log, and ``log recover`` returns every sample up to at most 200 periods (200 ms of its
    sample clock) before the last it recorded (in practice all of them), and the SQLite log
    passes its integrity check. The loss is judged in the producer's own sample clock, so it
    holds however loaded the host: a host that slows the process slows its samples too."""
    rng = np.random.default_rng(18)
    script = tmp_path / "producer.py"
    script.write_text(WRITER)
    config = load_config()
    limit = round(0.2 / config.simulation.control_period_s)
    for trial in range(10):
        log = tmp_path / f"run{trial}"
        progress = tmp_path / f"progress{trial}"
        child = subprocess.Popen(
            [sys.executable, str(script), str(log), str(progress)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            started = time.monotonic() + WAIT_S * 2
            while time.monotonic() < started and child.poll() is None:
                if progress.exists() and progress.stat().st_size == 8:
                    break
                time.sleep(0.01)
            assert child.poll() is None, child.stderr.read()  # type: ignore[union-attr]
            time.sleep(float(rng.uniform(0.2, 1.5)))  # a random moment, not a measurement
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=WAIT_S)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        last = int.from_bytes(progress.read_bytes(), "little")
        # the writer notices its parent has gone, takes what the ring held, closes the log
        closed_by = time.monotonic() + WAIT_S
        while time.monotonic() < closed_by and not read_samples(log / "timeseries.mcap").complete:
            time.sleep(0.05)
        done = subprocess.run(
            [sys.executable, "-m", "headmotion", "log", "recover", str(log), "--json"],
            capture_output=True,
            text=True,
            timeout=WAIT_S * 2,
            check=True,
        )
        report = json.loads(done.stdout)
        recovered = read_samples(log / "timeseries.mcap")
        seqs = recovered.rows[:, ROW.seq]
        assert recovered.complete and report["samples"] == len(seqs) and report["chunks"] >= 1
        assert np.array_equal(seqs, np.arange(len(seqs))), "a gap in the recovered samples"
        assert len(seqs) - 1 >= last - limit, (trial, last, len(seqs))
        _, events, _ = read_events(log)
        assert [e[2] for e in events if e[1] == "run"][-1] == "lost"
        storm = sum(1 for e in events if e[1] == "alarm")
        assert storm >= 1.5 * (len(seqs) - 100), (storm, len(seqs))  # none dropped
        with sqlite3.connect(log / "events.sqlite") as db:
            assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        forces = recovered.rows[:, ROW.force_n]
        assert math.isnan(forces[1]) and forces[0] == 0.0  # null came back as NaN
