"""A ``headmotion device-sim`` in its own process, on loopback, for the runtime's tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

START_TIMEOUT_S = 120.0  # the first start may compile the rig


class DeviceSimProcess:
    """The process, its port and the JSON event lines it has printed so far."""

    def __init__(self, args: list[str]) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "headmotion", "device-sim", "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.events: list[dict[str, Any]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        listening = self.wait_for("listening", START_TIMEOUT_S)
        self.port = int(listening["port"])

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))

    def wait_for(self, kind: str, timeout_s: float) -> dict[str, Any]:
        """The first event of ``kind``, waiting up to ``timeout_s``."""
        give_up = time.monotonic() + timeout_s
        while time.monotonic() < give_up:
            for event in self.events:
                if event["event"] == kind:
                    return event
            if self.process.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.01)
        stderr = self.process.stderr.read() if self.process.poll() is not None else ""  # type: ignore[union-attr]
        raise AssertionError(f"device-sim: no {kind!r} event in {timeout_s} s; {stderr}")

    def stop(self) -> dict[str, Any]:
        """Interrupt it and return its summary."""
        if self.process.poll() is None:
            self.process.send_signal(2)  # SIGINT: it prints its summary
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(timeout=5)
        return self.wait_for("summary", 0.1)

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.port}"


@pytest.fixture
def device_sim() -> Iterator[Any]:
    """Start device-sims with the given arguments; all are stopped at the end."""
    started: list[DeviceSimProcess] = []

    @contextmanager
    def start(*args: str) -> Iterator[DeviceSimProcess]:
        sim = DeviceSimProcess(list(args))
        started.append(sim)
        try:
            yield sim
        finally:
            if sim.process.poll() is None:
                sim.process.kill()
                sim.process.wait()

    yield start
    for sim in started:
        if sim.process.poll() is None:
            sim.process.kill()
            sim.process.wait()


def write_config(path: Path, text: str) -> Path:
    """A partial TOML config for a test."""
    path.write_text(text)
    return path
