"""The Monitor tab's link to a run, without Panel: a telemetry subscriber and a command client.

The dashboard only listens to the telemetry of ``headmotion run`` (:mod:`headmotion.runtime.
telemetry`) and sends the supervisor's safety requests on the run's command channel. It has no
way to drive the stage: the command channel accepts RETRACT, HOLD and a confirmed REARM, and
the supervisor in the run decides what they do.
"""

from __future__ import annotations

import collections
import json
import threading
import time
from typing import Any

import zmq

from headmotion.errors import UserError
from headmotion.runtime.telemetry import (
    DEFAULT_COMMANDS,
    TOPIC_SAMPLE,
    TOPIC_STATUS,
    parse_endpoint,
)

KEEP_SAMPLES = 3000
"""Telemetry samples kept in memory: 60 s at 50 Hz."""
COMMAND_TIMEOUT_S = 1.5
POLL_MS = 50


class TelemetryClient:
    """Subscribes to one run's telemetry in a thread of its own and keeps the recent samples.

    Parameters
    ----------
    endpoint
        ``tcp://HOST:PORT`` of the run's ``--telemetry``.
    """

    def __init__(self, endpoint: str, context: zmq.Context[Any] | None = None) -> None:
        self.endpoint = parse_endpoint("--attach", endpoint).url
        self._context = context or zmq.Context.instance()
        self._lock = threading.Lock()
        self._samples: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_SAMPLES)
        self.received = 0  # samples received so far; the index of the next one
        self.status: dict[str, Any] = {}
        self.last_message = 0.0  # time.monotonic() of the last message, 0 before any
        self.bad_messages = 0
        self.alarms_seen: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard-telemetry", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socket = self._context.socket(zmq.SUB)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.RCVHWM, 1000)
        socket.setsockopt(zmq.SUBSCRIBE, TOPIC_SAMPLE)
        socket.setsockopt(zmq.SUBSCRIBE, TOPIC_STATUS)
        socket.connect(self.endpoint)
        try:
            while not self._stop.is_set():
                if not socket.poll(POLL_MS):
                    continue
                try:
                    topic, data = socket.recv_multipart(flags=zmq.NOBLOCK)
                    message = json.loads(data)
                    if not isinstance(message, dict):
                        raise ValueError
                except (ValueError, zmq.ZMQError):
                    self.bad_messages += 1
                    continue
                with self._lock:
                    self.last_message = time.monotonic()
                    if topic == TOPIC_STATUS:
                        self.status = message
                    else:
                        self._samples.append(message)
                        self.received += 1
                        self.alarms_seen.update(message.get("alarm_names") or [])
        finally:
            socket.close(linger=0)

    def since(self, index: int) -> tuple[list[dict[str, Any]], int]:
        """The samples from ``index`` on (those still kept), and the index after them."""
        with self._lock:
            total = self.received
            kept = len(self._samples)
            first = max(index, total - kept)
            rows = list(self._samples)[first - (total - kept) :] if first < total else []
        return rows, total

    def latest(self) -> dict[str, Any] | None:
        """The last sample received, ``None`` before the first."""
        with self._lock:
            return self._samples[-1] if self._samples else None

    def age_s(self) -> float | None:
        """Seconds since the last message, ``None`` before the first."""
        return None if self.last_message == 0.0 else time.monotonic() - self.last_message

    def commands_endpoint(self) -> str | None:
        """The command channel the run announces in its status messages."""
        announced = self.status.get("commands")
        return announced if isinstance(announced, str) else None

    def close(self) -> None:
        """Stop the subscriber thread (bounded wait) and close its socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)


class TelemetryHub:
    """One subscriber per endpoint, shared by every browser session of the dashboard."""

    def __init__(self) -> None:
        self._clients: dict[str, TelemetryClient] = {}
        self._lock = threading.Lock()

    def client(self, endpoint: str) -> TelemetryClient:
        """The subscriber of ``endpoint``, started on first use.

        Raises
        ------
        UserError
            For an endpoint that is not ``tcp://HOST:PORT``.
        """
        url = parse_endpoint("--attach", endpoint).url
        with self._lock:
            if url not in self._clients:
                self._clients[url] = TelemetryClient(url)
            return self._clients[url]

    def close(self) -> None:
        """Close every subscriber."""
        with self._lock:
            for client in self._clients.values():
                client.close()
            self._clients.clear()


def send_request(
    endpoint: str | None, request: str, confirm: bool = False, timeout_s: float = COMMAND_TIMEOUT_S
) -> dict[str, Any]:
    """Send one safety request to a run's command channel and return its reply.

    Nothing else can be sent: there is no way to pass a setpoint. A request that is not a
    safety request, a REARM without ``confirm``, or an endpoint off loopback is refused here,
    before anything is sent.

    Parameters
    ----------
    endpoint
        ``tcp://HOST:PORT`` of the command channel on loopback (``None``: the default,
        ``tcp://127.0.0.1:9872``).
    request
        ``"RETRACT"``, ``"HOLD"`` or ``"REARM"``.
    confirm
        The operator's confirmation, required for REARM.
    timeout_s
        How long to wait for the answer.

    Returns
    -------
    dict
        The run's reply, ``{"ok": true, "request": NAME}`` or ``{"ok": false, "error": ...}``;
        ``{"ok": false, "error": ...}`` too when the request was refused here or not answered.
    """
    if request not in ("RETRACT", "HOLD", "REARM"):
        return {"ok": False, "error": f"{request!r} is not a safety request"}
    if request == "REARM" and not confirm:
        return {"ok": False, "error": "re-arming needs the confirmation"}
    try:
        url = parse_endpoint("commands", endpoint or DEFAULT_COMMANDS).url
    except UserError as exc:
        return {"ok": False, "error": str(exc)}
    body: dict[str, Any] = {"request": request}
    if request == "REARM":
        body["confirm"] = True
    context: zmq.Context[Any] = zmq.Context.instance()
    socket = context.socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVTIMEO, round(timeout_s * 1000))
    socket.setsockopt(zmq.SNDTIMEO, round(timeout_s * 1000))
    try:
        socket.connect(url)
        socket.send(json.dumps(body).encode("utf-8"))
        reply = json.loads(socket.recv())
        return reply if isinstance(reply, dict) else {"ok": False, "error": "bad reply"}
    except zmq.Again:
        return {"ok": False, "error": f"no answer from {url} within {timeout_s:g} s"}
    except (zmq.ZMQError, ValueError) as exc:
        return {"ok": False, "error": f"{url}: {exc}"}
    finally:
        socket.close(linger=0)
