"""``kill -9`` of a real ``headmotion run --procedure`` under an alarm storm, 10 times.

The run is in lock-step against ``device-sim --lockstep`` (so it holds under load), through a
proxy that, from the approach on, makes the force sensor and the encoder fail on alternate
samples: the supervisor raises a new alarm on every sample (1 000 events per second of the
sample clock; lock-step runs two to three times faster than real time here, so 2 000-3 000
a second of wall time). ``run`` is killed with SIGKILL at a random sample of the storm; its writer process (the log, apart from the loop) outlives it,
takes what the ring held and closes the log. ``log recover`` then returns every sample up
to at most 200 periods of the run's own sample clock before the last command the device
accepted, and the SQLite log passes ``PRAGMA integrity_check``. Losses are judged in sample
periods, never in wall time, so the criterion holds however loaded the host is.

A ``kill -9`` of the whole process group (the writer with it) leaves a torn log that
``log recover`` reads up to its last flush.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np

from headmotion.runtime import protocol as wire
from headmotion.runtime.logs import ROW, read_events, read_samples
from tests.runtime.conftest import write_config

TRIALS = 10
FROM_SEQ = 600
LOSS_PERIODS = 200
WAIT_S = 120.0  # the longest any step is waited for, however loaded the host
CONFIG = """
[runtime]
silence_timeout_s = 2.0
answer_timeout_s = 30.0
"""
FLAGS_AT = wire.HEADER_SIZE + wire.SAMPLE_AT.flags
SAMPLE_SIZE = wire.HEADER_SIZE + wire.SAMPLE_SIZE


class FlakySensors:
    """Forwards runtime <-> device on loopback; on the way back, from sample FROM_SEQ on (the
    approach), every odd sample loses its force reading and every even one its position (their
    valid flags cleared, the CRC made again), so that each sample raises an alarm the one
    before did not (never more than one reading missing in a row: the procedure goes on until
    the touch, where it trips)."""

    def __init__(self, device_port: int) -> None:
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind(("127.0.0.1", 0))
        self.device_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.device_side.bind(("127.0.0.1", 0))
        self.device_side.connect(("127.0.0.1", device_port))
        self.port = self.runtime_side.getsockname()[1]
        self.runtime: tuple[str, int] | None = None
        self.flaked = 0
        self.stop = threading.Event()
        self.threads = [
            threading.Thread(target=self._upstream, daemon=True),
            threading.Thread(target=self._downstream, daemon=True),
        ]
        for thread in self.threads:
            thread.start()

    def _upstream(self) -> None:
        self.runtime_side.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data, self.runtime = self.runtime_side.recvfrom(256)
            except TimeoutError:
                continue
            self.device_side.send(data)

    def _downstream(self) -> None:
        self.device_side.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data = bytearray(self.device_side.recv(256))
            except (TimeoutError, ConnectionRefusedError):
                continue
            seq = int.from_bytes(data[4:8], "little")
            if data[3] == wire.SAMPLE and len(data) == SAMPLE_SIZE + 4 and seq >= FROM_SEQ:
                flags = int.from_bytes(data[FLAGS_AT : FLAGS_AT + 4], "little")
                flags &= ~(wire.FORCE_VALID if seq % 2 else wire.POSITION_VALID)
                data[FLAGS_AT : FLAGS_AT + 4] = flags.to_bytes(4, "little")
                data[SAMPLE_SIZE:] = zlib.crc32(bytes(data[:SAMPLE_SIZE])).to_bytes(4, "little")
                self.flaked += 1
            if self.runtime is not None:
                self.runtime_side.sendto(bytes(data), self.runtime)

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join()
        self.runtime_side.close()
        self.device_side.close()


def samples_on_disk(log: Path) -> int:
    path = log / "events.sqlite"
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.05) as db:
            found = db.execute("SELECT max(samples) FROM flushes").fetchone()[0]
    except sqlite3.Error:
        return 0
    return int(found or 0)


def start_run(url: str, config_file: Path, log: Path, **popen: object) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            *(sys.executable, "-m", "headmotion", "run", "--lockstep", "--device", url),
            *("--procedure", "--config", str(config_file), "--log", str(log), "--json"),
            *("--no-telemetry", "--no-commands"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        **popen,  # type: ignore[arg-type]
    )


def kill_at(run: subprocess.Popen[bytes], log: Path, samples: int, group: bool) -> None:
    """SIGKILL once the log has ``samples`` samples on disk (the loop is a little ahead)."""
    give_up = time.monotonic() + WAIT_S
    while time.monotonic() < give_up and run.poll() is None and samples_on_disk(log) < samples:
        time.sleep(0.005)
    assert run.poll() is None, run.stderr.read()  # type: ignore[union-attr]
    if group:
        os.killpg(run.pid, signal.SIGKILL)
    else:
        os.kill(run.pid, signal.SIGKILL)
    run.wait(timeout=WAIT_S)


def writer_notes(log: Path) -> dict:
    _, events, _ = read_events(log)
    found = [json.loads(e[4]) for e in events if e[1] == "run" and e[2] == "writer"]
    assert found, events[:5]
    return found[0]


def recover(log: Path) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "headmotion", "log", "recover", str(log), "--json"],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        check=True,
    )
    return json.loads(done.stdout)


def test_kill_9_of_run_under_an_alarm_storm_loses_at_most_200_periods(
    device_sim, tmp_path: Path
) -> None:
    rng = np.random.default_rng(18)
    config_file = write_config(tmp_path / "crash.toml", CONFIG)
    for trial in range(TRIALS):
        log = tmp_path / f"run{trial}"
        with device_sim("--lockstep", "--config", str(config_file)) as sim:
            proxy = FlakySensors(sim.port)
            run = start_run(f"udp://127.0.0.1:{proxy.port}", config_file, log)
            try:
                # a random moment of the storm (from FROM_SEQ to the touch, near 2 400)
                kill_at(run, log, int(rng.integers(FROM_SEQ + 200, 2000)), group=False)
                assert run.returncode == -signal.SIGKILL
                # the device takes the silent controller for gone: its last accepted command
                trip = sim.wait_for("watchdog", WAIT_S)
                # the writer outlives the loop: it notes the loss and closes the log whole
                give_up = time.monotonic() + WAIT_S
                while (
                    time.monotonic() < give_up
                    and not read_samples(log / "timeseries.mcap").complete
                ):
                    time.sleep(0.05)
            finally:
                if run.poll() is None:
                    run.kill()
                    run.wait()
                proxy.close()
            sim.stop()
        report = recover(log)
        recovered = read_samples(log / "timeseries.mcap")
        assert recovered.complete and report["samples"] == len(recovered.rows)
        seqs = recovered.rows[:, ROW.seq]
        assert np.array_equal(seqs, np.arange(seqs[0], seqs[0] + len(seqs))), "a gap"
        last_command = int(trip["last_command_seq"])
        assert seqs[-1] >= last_command - LOSS_PERIODS, (trial, seqs[-1], last_command)
        _, events, _ = read_events(log)
        alarms = [e for e in events if e[1] == "alarm"]
        stormy = np.count_nonzero(seqs >= FROM_SEQ)
        assert len(alarms) >= stormy, (len(alarms), stormy)  # a new alarm every sample
        assert [e[2] for e in events if e[1] == "run"][-1] == "lost"
        with sqlite3.connect(log / "events.sqlite") as db:
            assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_kill_9_of_the_whole_process_group_leaves_a_recoverable_log(
    device_sim, tmp_path: Path
) -> None:
    config_file = write_config(tmp_path / "crash.toml", CONFIG)
    log = tmp_path / "run"
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        proxy = FlakySensors(sim.port)
        run = start_run(f"udp://127.0.0.1:{proxy.port}", config_file, log, start_new_session=True)
        try:
            kill_at(run, log, 1200, group=True)
        finally:
            if run.poll() is None:
                os.killpg(run.pid, signal.SIGKILL)
                run.wait()
            proxy.close()
        sim.stop()
    ring = writer_notes(log)["ring"]
    Path("/dev/shm", ring.lstrip("/")).unlink(missing_ok=True)  # its owners were all killed
    _, _, flushes = read_events(log)
    report = recover(log)
    recovered = read_samples(log / "timeseries.mcap")
    assert not recovered.complete  # torn: nobody closed it
    assert flushes and report["samples"] == len(recovered.rows) >= flushes[-1][0] > 0
    seqs = recovered.rows[:, ROW.seq]
    assert np.array_equal(seqs, np.arange(seqs[0], seqs[0] + len(seqs)))
    with sqlite3.connect(log / "events.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
