"""The writer process of ``headmotion run``: the log, telemetry, the command channel and the
status line, apart from the loop.

The loop's process keeps only the loop: no helper thread shares its interpreter lock. Each
period the loop copies its row into a :class:`~headmotion.runtime.ring.SharedRing` and, now
and then, an event; this process (``python -m headmotion.runtime.writer``, started by
:class:`WriterProcess`) takes them every :data:`POLL_S` and hands them to the
:class:`~headmotion.runtime.logs.RunLog` (MCAP and SQLite) and to the telemetry publisher,
serves the command channel (its requests go back to the loop through the ring) and draws the
status line from the values the loop keeps in the ring.

It outlives the loop: when the loop's process ends without closing the run (a crash, a
``kill -9``), this process notices that its parent has gone, takes what the ring still
holds, notes a ``run``/``lost`` event and closes the log whole (chunk indexes, summary,
footer). It ignores SIGINT and SIGTERM (a Ctrl-C reaches the whole process group; the loop
ends the run and then closes this process). A ``kill -9`` of the whole group leaves the log
torn at its last flush, which ``headmotion log recover`` reads.

The handshake is one JSON line each way on the pipes: the parent sends the ring's name, the
config's TOML, the log folder and the channels' endpoints; the child answers ``{"ready":
...}`` with the bound endpoints, or ``{"error": message}`` (a folder it cannot write, a port
taken), and at the end ``{"closed": ...}`` with its counts.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from headmotion.config import Config, build_config, to_toml
from headmotion.errors import UserError
from headmotion.procedure import supervisor as sup
from headmotion.runtime.logs import N_ROW, ROW, RunLog
from headmotion.runtime.ring import HEADER, LoopRequests, SharedRing
from headmotion.runtime.telemetry import Endpoint, RuntimeChannels

POLL_S = 0.002
"""How often the writer looks at the ring: 2 periods at 1 kHz, well inside the ring's
16 384 rows (16 s) and the log's flush period."""
START_TIMEOUT_S = 300.0
"""How long the parent waits for the writer to be ready (imports on a loaded host)."""
CLOSE_TIMEOUT_S = 60.0
"""How long the parent waits for the writer to close the log."""
ALLOWED = (sup.REQUEST_HOLD, sup.REQUEST_RETRACT, sup.REQUEST_REARM)


class WriterRequests:
    """The command server's request source in the writer: safety requests go to the ring."""

    def __init__(self, ring: SharedRing) -> None:
        self.ring = ring

    def submit(self, request: int) -> bool:
        """Hand ``request`` to the loop if it is a safety request.

        Parameters
        ----------
        request
            ``REQUEST_HOLD``, ``REQUEST_RETRACT`` or ``REQUEST_REARM``.

        Returns
        -------
        bool
            Whether it was handed on.
        """
        if request not in ALLOWED:
            return False
        self.ring.submit_request(request)
        return True


class StatusLine:
    """A one-line status on stderr, refreshed from the loop's values by its own thread.

    Parameters
    ----------
    values
        The loop's status values (:class:`headmotion.runtime.loop.Status`).
    interval_s
        The refresh, s (``runtime.status_interval_s``).
    enabled
        Draw it at all (stderr a terminal, no ``--json``).
    """

    def __init__(self, values: Any, interval_s: float, enabled: bool) -> None:
        self.values = values
        self.interval = interval_s
        self.enabled = enabled
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        if self.enabled:
            self._thread.start()

    def _run(self) -> None:
        from rich.console import Console
        from rich.live import Live
        from rich.text import Text

        from headmotion.procedure import steps

        with Live(
            console=Console(stderr=True), refresh_per_second=1.0 / self.interval, transient=True
        ) as live:
            while not self._stop.wait(self.interval):
                values = self.values
                state = steps.STATE_NAMES[int(values[1])]
                mode = sup.MODE_NAMES[int(values[2])]
                live.update(
                    Text(
                        f"{int(values[0])} samples | {state} | {mode} | F {values[3]:.4f} N | "
                        f"worst lateness {values[4]:.0f} µs | lost {int(values[5])}"
                    )
                )

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()


def _endpoint(value: list[Any] | None) -> Endpoint | None:
    return None if value is None else Endpoint(str(value[0]), int(value[1]))


def _reply(document: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(document) + "\n")
    sys.stdout.flush()


def serve(spec: dict[str, Any]) -> int:
    """The writer process's work, from the parent's handshake line.

    Parameters
    ----------
    spec
        ``ring``, ``config_toml``, ``log`` (a folder or null), ``telemetry`` and ``commands``
        (``[host, port]`` or null), ``fallback`` (two booleans), ``status_line``, ``parent``
        (the loop's pid).

    Returns
    -------
    int
        The exit code: 0, or 2 when the log or a channel could not be opened.
    """
    config: Config = build_config(tomllib.loads(spec["config_toml"]), "the run's config")
    runtime = config.runtime
    ring = SharedRing(name=spec["ring"])
    log: RunLog | None = None
    channels: RuntimeChannels | None = None
    try:
        if spec["log"] is not None:
            log = RunLog(
                spec["log"],
                config,
                runtime.log_ring_samples,
                runtime.log_flush_s,
                runtime.log_reserve_bytes,
            )
        channels = RuntimeChannels(
            config,
            WriterRequests(ring),
            _endpoint(spec["telemetry"]),
            _endpoint(spec["commands"]),
            tuple(spec["fallback"]),
            log.event if log is not None else None,
        )
    except UserError as exc:
        if log is not None:
            log.close()
        _reply({"error": str(exc)})
        ring.close()
        return 2
    where = channels.describe()
    _reply({"ready": True, "channels": where, "fell_back": channels.fell_back})
    if log is not None:
        # the ring's name: a kill -9 of the whole process group leaves it in /dev/shm
        log.event(0.0, "run", "writer", "", json.dumps({"pid": os.getpid(), "ring": ring.name}))
        log.event(0.0, "run", "channels", "", json.dumps(where))
    status = StatusLine(ring.status, runtime.status_interval_s, bool(spec["status_line"]))
    channels.start()
    status.start()
    parent = int(spec["parent"])
    rows = np.zeros((ring.capacity, N_ROW))
    on_sample = channels.on_sample
    last_t_s = 0.0
    lost = False

    def drain() -> int:
        nonlocal last_t_s
        count = ring.take_rows(rows)
        for at in range(count):
            row = rows[at]
            if log is not None:
                log.record(row)
            if on_sample is not None:
                on_sample(row)
        if count:
            last_t_s = float(rows[count - 1, ROW.t_s])
        events = ring.take_events()
        if log is not None:
            for t_s, wall_time, kind, state, alarm, detail in events:
                log.event(t_s, kind, state, alarm, detail, wall_time=wall_time)
            ring.header[HEADER.disk_full] = 1.0 if log.disk_full else 0.0
            ring.header[HEADER.log_overflow] = log.overflow
        return count + len(events)

    try:
        while True:
            closed = ring.header[HEADER.closed] != 0.0  # before the drain: all before it is taken
            moved = drain()
            if closed:
                break
            if os.getppid() != parent:  # the loop's process has gone without closing the run
                drain()
                lost = True
                break
            if not moved:
                time.sleep(POLL_S)
    finally:
        status.stop()
        if log is not None and lost:
            log.event(
                last_t_s,
                "run",
                "lost",
                "",
                "the loop's process ended without closing the run; logged up to its last row",
            )
        channels.close()
        counts = channels.counts()
        if log is not None:
            log.close()
            ring.header[HEADER.log_overflow] = log.overflow
        dropped = ring.dropped
        ring.close()
    if not lost:
        _reply({"closed": True, "counts": counts, "ring_dropped": dropped})
    return 0


def main() -> int:
    """``python -m headmotion.runtime.writer``: read the handshake from stdin and serve.

    Returns
    -------
    int
        The exit code.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the loop ends the run, then closes this
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    line = sys.stdin.readline()
    if not line:
        return 2
    return serve(json.loads(line))


class WriterProcess:
    """The loop's end of the writer process: the ring, the process, its bound endpoints.

    Parameters
    ----------
    config
        The run's configuration (sent as TOML).
    log
        The log folder, or None for no log.
    telemetry, commands
        The channels' endpoints, or None for off.
    fallback
        For each, whether a taken default port falls back to a free one.
    status_line
        Draw the status line on stderr.

    Raises
    ------
    UserError
        The writer's one line when it cannot open the log or a channel.
    """

    def __init__(
        self,
        config: Config,
        log: str | Path | None,
        telemetry: Endpoint | None = None,
        commands: Endpoint | None = None,
        fallback: tuple[bool, bool] = (False, False),
        status_line: bool = False,
    ) -> None:
        self.ring = SharedRing(config.runtime.log_ring_samples)
        self.requests = LoopRequests(self.ring)
        self.final: dict[str, Any] = {}
        spec = {
            "ring": self.ring.name,
            "config_toml": to_toml(config),
            "log": None if log is None else str(log),
            "telemetry": None if telemetry is None else [telemetry.host, telemetry.port],
            "commands": None if commands is None else [commands.host, commands.port],
            "fallback": list(fallback),
            "status_line": status_line,
            "parent": os.getpid(),
        }
        self.process = subprocess.Popen(
            [sys.executable, "-m", "headmotion.runtime.writer"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(json.dumps(spec) + "\n")
        self.process.stdin.close()
        answer = self._answer(START_TIMEOUT_S)
        if "error" in answer or "ready" not in answer:
            self.process.wait()
            self.ring.close()
            raise UserError(answer.get("error", "the log writer process did not start"))
        self.channels: dict[str, Any] = answer["channels"]
        self.fell_back: list[str] = answer["fell_back"]

    def _answer(self, timeout_s: float) -> dict[str, Any]:
        stdout = self.process.stdout
        assert stdout is not None
        ready, _, _ = select.select([stdout], [], [], timeout_s)
        if not ready:
            self.process.kill()
            return {"error": f"the log writer process did not answer in {timeout_s:g} s"}
        line = stdout.readline()
        if not line:
            code = self.process.wait()
            return {"error": f"the log writer process ended (exit code {code})"}
        answer: dict[str, Any] = json.loads(line)
        return answer

    @property
    def log(self) -> SharedRing:
        """The loop's log: the ring (``record``, ``event``, ``overflow``, ``disk_full``)."""
        return self.ring

    def close(self) -> dict[str, Any]:
        """Tell the writer the run has ended, wait for it to close the log, free the ring.

        Returns
        -------
        dict
            The writer's last answer: the telemetry and command counts.
        """
        if self.ring.header is None:
            return self.final
        self.ring.header[HEADER.closed] = 1.0
        self.final = self._answer(CLOSE_TIMEOUT_S)
        try:
            self.process.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.ring.close()
        return self.final


if __name__ == "__main__":
    sys.exit(main())
