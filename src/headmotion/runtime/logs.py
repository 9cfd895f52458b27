"""Crash-safe run logs, written off the control loop.

A run's log directory holds:

``timeseries.mcap``
    Every sample, on the channel ``/device`` with the JSON schema :data:`SAMPLE_SCHEMA`
    (Foxglove and ``@mcap/core`` open it). Strict JSON: a value that is not a number (the
    readings of a missed sample) is ``null``, and ``fresh`` says whether the sample arrived.
    Written in uncompressed chunks, one closed and fsync'd every ``runtime.log_flush_s``
    whatever else happens, with chunk indexes and a summary when the log is closed: a crash
    loses at most the chunk in progress, and ``headmotion log recover`` reads a torn file up
    to its last complete chunk.
``events.sqlite``
    SQLite in WAL mode: state changes, alarms and run markers (``events``); the run's config
    (TOML) with its SHA-256 and the software versions (``run``); and one row per time-series
    flush with the number of samples on disk then (``flushes``). The events queued since the
    last flush go in with that flush's row, one transaction per flush, however many there
    are (an alarm storm costs one commit, not one per event).
``safety.reserve``
    Space allocated at the start. When the disk is full, the time series stops, an alarm is
    raised, and the safety events go on into this file in fixed 256-byte slots.

The loop never blocks on the log. In ``headmotion run`` the log is written by a process of
its own (:mod:`headmotion.runtime.writer`), which takes the samples and events from a ring in
shared memory (:mod:`headmotion.runtime.ring`) and hands them to a :class:`RunLog` there. A
:class:`RunLog` copies each sample into a preallocated ring (:meth:`RunLog.record`), and pushes
events to a bounded queue without waiting (:meth:`RunLog.event`); a writer thread drains both.
Used in the loop's own process (as ``benchmarks/runtime.py --log-in-process`` does, to compare),
that thread shares the loop's interpreter lock.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config, to_toml
from headmotion.errors import UserError
from headmotion.layout import field_names, packed


class LogRow(NamedTuple):
    """One logged sample: field sizes (all 1); the names are the time-series fields."""

    t_s: int = 1  # device time
    seq: int = 1
    position_mm: int = 1
    force_n: int = 1
    cutter_mm: int = 1
    sample_flags: int = 1
    command_v: int = 1
    cutter_target_mm: int = 1
    enable: int = 1
    accepted: int = 1
    procedure_state: int = 1
    supervisor_state: int = 1
    alarms: int = 1
    d_hat_mm: int = 1
    force_reference_n: int = 1
    lateness_us: int = 1  # arrival after the sample was due, µs (negative: early)
    compute_us: int = 1  # the controller's CPU time for this sample


ROW, N_ROW = packed(LogRow)
ROW_FIELDS = field_names(LogRow)
CHANNEL = "/device"
SAMPLE_SCHEMA: dict[str, Any] = {
    "title": "headmotion.Sample",
    "description": "One control period of headmotion run: the device's sample and the command. "
    "A value that is not a number (the readings of a missed sample) is null; fresh says "
    "whether the sample arrived.",
    "type": "object",
    "properties": {
        **{name: {"type": ["number", "null"]} for name in ROW_FIELDS},
        "fresh": {"type": "boolean"},
    },
    "required": [*ROW_FIELDS, "fresh"],
}
RESERVE_SLOT = 256
TIMESERIES = "timeseries.mcap"
EVENTS = "events.sqlite"
RESERVE = "safety.reserve"


class DiskBudget:
    """A file wrapper that fails with ENOSPC past a byte budget: a full disk, by injection."""

    def __init__(self, handle: IO[bytes], budget: int) -> None:
        self.handle = handle
        self.left = budget

    def write(self, data: bytes) -> int:
        """Write ``data`` while the budget lasts, else fail as a full disk does.

        Parameters
        ----------
        data
            The bytes.

        Returns
        -------
        int
            Bytes written.

        Raises
        ------
        OSError
            ``ENOSPC`` once the budget is spent.
        """
        if len(data) > self.left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.left -= len(data)
        return self.handle.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.handle, name)


def config_hash(config: Config) -> str:
    """The SHA-256 of the config's TOML.

    Parameters
    ----------
    config
        The configuration.

    Returns
    -------
    str
        The hex digest.
    """
    return hashlib.sha256(to_toml(config).encode("utf-8")).hexdigest()


def software_versions() -> dict[str, str]:
    """Versions of headmotion and the libraries that shape its numbers.

    Returns
    -------
    dict
        Package name to version.
    """
    names = ("headmotion", "numpy", "numba", "scipy", "control", "mcap")
    found = {}
    for name in names:
        try:
            found[name] = version(name)
        except Exception:
            found[name] = "not installed"
    return found


class RunLog:
    """The log of one run (see the module notes).

    Parameters
    ----------
    directory
        Created if needed; must be writable.
    config
        Stored with its hash.
    ring_samples, flush_s, reserve_bytes
        ``runtime.log_ring_samples``, ``log_flush_s`` and ``log_reserve_bytes``.
    disk_budget_bytes
        For tests: the time-series file fails with ENOSPC past this many bytes.

    Raises
    ------
    UserError
        When the directory cannot be created or written.
    """

    def __init__(
        self,
        directory: str | Path,
        config: Config,
        ring_samples: int,
        flush_s: float,
        reserve_bytes: int,
        disk_budget_bytes: int | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._reserve = open(self.directory / RESERVE, "w+b")
            os.posix_fallocate(self._reserve.fileno(), 0, reserve_bytes)
            self._file: Any = open(self.directory / TIMESERIES, "wb")
            self._db = sqlite3.connect(self.directory / EVENTS, check_same_thread=False)
        except (OSError, sqlite3.Error) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            raise UserError(f"--log {self.directory}: cannot write there ({reason})") from None
        self._reserve_size = reserve_bytes
        self._reserve_at = 0
        if disk_budget_bytes is not None:
            self._file = DiskBudget(self._file, disk_budget_bytes)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(
            """
            CREATE TABLE IF NOT EXISTS run (key TEXT PRIMARY KEY, value TEXT);
            CREATE TABLE IF NOT EXISTS events (
                id INTEGER PRIMARY KEY, t_s REAL, wall_time REAL, kind TEXT,
                state TEXT, alarm TEXT, detail TEXT);
            CREATE TABLE IF NOT EXISTS flushes (samples INTEGER, t_s REAL, wall_time REAL);
            """
        )
        run_rows = {
            "config_toml": to_toml(config),
            "config_sha256": config_hash(config),
            "versions": json.dumps(software_versions()),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self._db.executemany("INSERT OR REPLACE INTO run VALUES (?, ?)", run_rows.items())
        self._db.commit()
        # uncompressed chunks, closed at each flush (never by size): what is on disk is whole
        self._writer = Writer(self._file, chunk_size=1 << 40, compression=CompressionType.NONE)
        self._writer.start(profile="", library=f"headmotion {software_versions()['headmotion']}")
        schema = self._writer.register_schema(
            name="headmotion.Sample",
            encoding="jsonschema",
            data=json.dumps(SAMPLE_SCHEMA).encode("utf-8"),
        )
        self._channel = self._writer.register_channel(
            topic=CHANNEL, message_encoding="json", schema_id=schema
        )
        self._writer.flush()
        self.ring = np.zeros((ring_samples, N_ROW))
        self.head = 0  # rows the loop has written
        self.written = 0  # rows on their way to disk
        self.flushed = 0  # rows on disk at the last flush
        self.overflow = 0  # rows the writer could not keep up with
        self.dropped_events = 0
        self.disk_full = False
        self._events: queue.Queue[tuple[Any, ...]] = queue.Queue(maxsize=4096)
        self._flush_s = flush_s
        self._flush_rows = max(1, round(flush_s / config.simulation.control_period_s))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="headmotion-log", daemon=True)
        self._thread.start()

    # -- the loop's side: never blocks ------------------------------------------------------

    def record(self, row: NDArray[np.float64]) -> None:
        """Copy one sample into the ring (the loop's call: no allocation, no wait).

        Parameters
        ----------
        row
            One row of :data:`ROW`.
        """
        self.ring[self.head % len(self.ring)] = row
        self.head += 1

    def event(
        self,
        t_s: float,
        kind: str,
        state: str = "",
        alarm: str = "",
        detail: str = "",
        wall_time: float | None = None,
    ) -> None:
        """Queue an event for the next flush's commit; counted and dropped if the queue is
        full.

        Parameters
        ----------
        t_s
            The device's time, s.
        kind
            ``state``, ``alarm``, ``device``, ...
        state, alarm, detail
            What happened.
        wall_time
            When it happened (``time.time()``); default now.
        """
        stamp = time.time() if wall_time is None else wall_time
        try:
            self._events.put_nowait((t_s, stamp, kind, state, alarm, detail))
        except queue.Full:
            self.dropped_events += 1

    # -- the writer thread ----------------------------------------------------------------

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_s
        while not self._stop.is_set():
            # on a fixed schedule, whatever the event rate: rows are encoded in between
            self._stop.wait(max(min(next_flush - time.monotonic(), 0.01), 0.0))
            # every flush_s of the samples' own time (the drain) and every flush_s of wall
            # time: the loss is bounded in both
            self._drain_in_chunks()
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = max(next_flush + self._flush_s, time.monotonic())
        self._drain_in_chunks()
        self._flush()

    def _drain_in_chunks(self) -> None:
        """Write the rows waiting, closing a chunk after every flush period of them, however
        far behind the writer is: a lock-step run goes faster than the wall clock, and one
        drain must not write more than a chunk's worth before it is closed."""
        while self._drain_rows(self.flushed + self._flush_rows):
            self._flush()

    def _drain_rows(self, limit: int) -> bool:
        """Encode the rows from ``written`` up to ``limit`` (or the head); whether a whole
        flush's worth is now waiting to be closed."""
        head = self.head
        if head - self.written > len(self.ring):
            self.overflow += head - self.written - len(self.ring)
            self.written = head - len(self.ring)
        if self.disk_full:
            self.written = head
            return False
        end = min(head, max(limit, self.written))
        try:
            while self.written < end:
                row = self.ring[self.written % len(self.ring)]
                stamp = max(round(float(row[ROW.t_s]) * 1e9), 0)
                self._writer.add_message(
                    channel_id=self._channel,
                    log_time=stamp,
                    publish_time=stamp,
                    data=message_json(row),
                    sequence=int(row[ROW.seq]) & 0xFFFFFFFF,
                )
                self.written += 1
        except OSError as exc:
            self._disk_full(exc)
            return False
        return self.written - self.flushed >= self._flush_rows

    def _flush(self) -> None:
        """Close the chunk in progress and fsync it; then the events and the flush's row, in
        one transaction."""
        if not self.disk_full:
            try:
                self._writer.flush()  # the chunk in progress is closed: on disk it is whole
                os.fsync(self._file.fileno())
                self.flushed = self.written
            except OSError as exc:
                self._disk_full(exc)
        events = []
        while True:
            try:
                events.append(self._events.get_nowait())
            except queue.Empty:
                break
        if self.disk_full:
            for event in events:
                self._reserve_write(event)
            return
        t_s = (
            float(self.ring[(self.written - 1) % len(self.ring), ROW.t_s]) if self.written else 0.0
        )
        try:
            with self._db:  # one transaction: every event since the last flush, and the flush
                self._db.executemany(
                    "INSERT INTO events (t_s, wall_time, kind, state, alarm, detail) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    events,
                )
                self._db.execute(
                    "INSERT INTO flushes VALUES (?, ?, ?)", (self.flushed, t_s, time.time())
                )
        except sqlite3.Error as exc:
            self._disk_full(exc)
            for event in events:
                self._reserve_write(event)

    def _disk_full(self, exc: BaseException) -> None:
        if self.disk_full:
            return
        self.disk_full = True
        t_s = (
            float(self.ring[(self.written - 1) % len(self.ring), ROW.t_s]) if self.written else 0.0
        )
        self._reserve_write((t_s, time.time(), "alarm", "", "log-disk-full", str(exc)))

    def _reserve_write(self, event: tuple[Any, ...]) -> None:
        """Write an event into the reserved space: fixed slots, no new blocks needed."""
        if self._reserve_at + RESERVE_SLOT > self._reserve_size:
            return
        text = json.dumps(
            dict(zip(("t_s", "wall_time", "kind", "state", "alarm", "detail"), event, strict=True))
        )
        slot = text.encode("utf-8")[: RESERVE_SLOT - 1].ljust(RESERVE_SLOT - 1) + b"\n"
        try:
            os.pwrite(self._reserve.fileno(), slot, self._reserve_at)
            os.fsync(self._reserve.fileno())
            self._reserve_at += RESERVE_SLOT
        except OSError:
            pass  # nowhere left to write: the alarm already stands in the run's result

    def close(self) -> None:
        """Drain, flush and finish the files (the MCAP gets its footer)."""
        self._stop.set()
        self._thread.join()
        if not self.disk_full:
            try:
                self._writer.finish()  # the chunk indexes, the summary and the footer
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as exc:
                self._disk_full(exc)
        self._file.close()
        self._reserve.close()
        self._db.close()


def message_json(row: NDArray[np.float64]) -> bytes:
    """One row as the strict JSON of :data:`SAMPLE_SCHEMA`: ``null`` for what is not a number.

    Parameters
    ----------
    row
        One row of :data:`ROW`.

    Returns
    -------
    bytes
        The message, UTF-8.
    """
    values = row.tolist()
    message: dict[str, Any] = {
        name: (value if math.isfinite(value) else None)
        for name, value in zip(ROW_FIELDS, values, strict=True)
    }
    message["fresh"] = math.isfinite(values[ROW.position_mm]) or math.isfinite(values[ROW.force_n])
    return json.dumps(message, allow_nan=False).encode("utf-8")


# -- reading a log back -----------------------------------------------------------------------


@dataclass
class Recovered:
    """The samples read back from a time-series file, and how far the file was whole."""

    rows: NDArray[np.float64]
    complete: bool
    error: str = ""
    chunks: int = 0  # complete chunks read
    last_chunk_end_s: float = math.nan  # the last sample time of the last complete chunk


def _row(message: dict[str, Any]) -> list[float]:
    return [math.nan if (v := message.get(name)) is None else float(v) for name in ROW_FIELDS]


def read_samples(path: str | Path) -> Recovered:
    """Every sample of a ``timeseries.mcap``, up to its last complete chunk if it is torn.

    Parameters
    ----------
    path
        The ``timeseries.mcap`` file.

    Returns
    -------
    Recovered
        The rows, whether the file was complete, and how many whole chunks it held.

    Raises
    ------
    UserError
        When the file cannot be read or is not an MCAP file.
    """
    from mcap.exceptions import McapError
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    path = Path(path)
    try:
        handle = path.open("rb")
    except OSError as exc:
        raise UserError(f"{path}: cannot read it ({exc.strerror})") from None
    rows: list[list[float]] = []
    chunks = 0
    last_end = math.nan
    complete, error = True, ""
    with handle:
        try:
            for record in StreamReader(handle, skip_magic=False, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    # a chunk is yielded only once it has been read whole
                    found = [
                        _row(json.loads(inner.data))
                        for inner in breakup_chunk(record)
                        if isinstance(inner, Message)
                    ]
                    rows.extend(found)
                    chunks += 1
                    if found:
                        last_end = found[-1][ROW.t_s]
                elif isinstance(record, Message):  # an unchunked file (older logs)
                    rows.append(_row(json.loads(record.data)))
        except (McapError, EOFError, ValueError, UnicodeDecodeError, OSError) as exc:
            if not rows and "magic" in str(exc).lower():
                raise UserError(f"{path}: not an MCAP file ({exc})") from None
            complete, error = False, f"{type(exc).__name__}: {exc}"
        except Exception as exc:
            complete, error = False, f"{type(exc).__name__}: {exc}"
    return Recovered(
        np.array(rows, dtype=float).reshape(-1, N_ROW), complete, error, chunks, last_end
    )


def write_samples_mcap(path: str | Path, rows: NDArray[np.float64]) -> None:
    """A complete MCAP file of ``rows`` (the output of ``log recover``).

    Parameters
    ----------
    path
        Where to write it.
    rows
        Rows of :data:`ROW`.
    """
    from mcap.writer import CompressionType, Writer

    from headmotion.io import atomic_path

    with atomic_path(path) as temporary, temporary.open("wb") as handle:
        writer = Writer(handle, compression=CompressionType.NONE)
        writer.start(profile="", library="headmotion log recover")
        schema = writer.register_schema(
            name="headmotion.Sample",
            encoding="jsonschema",
            data=json.dumps(SAMPLE_SCHEMA).encode("utf-8"),
        )
        channel = writer.register_channel(topic=CHANNEL, message_encoding="json", schema_id=schema)
        for row in rows:
            stamp = max(round(float(row[ROW.t_s]) * 1e9), 0)
            writer.add_message(
                channel_id=channel,
                log_time=stamp,
                publish_time=stamp,
                data=message_json(row),
                sequence=int(row[ROW.seq]) & 0xFFFFFFFF,
            )
        writer.finish()


def read_events(
    directory: str | Path,
) -> tuple[dict[str, str], list[tuple[Any, ...]], list[tuple[Any, ...]]]:
    """The ``run`` entries, the events and the flushes of a log directory.

    Parameters
    ----------
    directory
        The log directory.

    Returns
    -------
    run, events, flushes
        The ``run`` entries as a dict, and the event and flush rows.
    """
    path = Path(directory) / EVENTS
    if not path.exists():
        raise UserError(f"{directory}: no {EVENTS} here (is it a headmotion run's --log folder?)")
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            run = dict(db.execute("SELECT key, value FROM run").fetchall())
            events = db.execute(
                "SELECT t_s, kind, state, alarm, detail FROM events ORDER BY id"
            ).fetchall()
            flushes = db.execute("SELECT samples, t_s FROM flushes ORDER BY rowid").fetchall()
    except sqlite3.Error as exc:
        raise UserError(f"{path}: cannot read the event log ({exc})") from None
    return run, events, flushes


def reserved_events(directory: str | Path) -> Iterator[dict[str, Any]]:
    """The safety events written into the reserved space on a full disk.

    Parameters
    ----------
    directory
        The log directory.

    Yields
    ------
    dict
        Each event.
    """
    path = Path(directory) / RESERVE
    if not path.exists():
        return
    data = path.read_bytes()
    for at in range(0, len(data) - RESERVE_SLOT + 1, RESERVE_SLOT):
        slot = data[at : at + RESERVE_SLOT]
        if not slot.strip(b"\x00 \n"):
            return
        yield json.loads(slot.decode("utf-8"))
