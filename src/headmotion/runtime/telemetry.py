"""Telemetry and the command channel of ``headmotion run``, over ZeroMQ on loopback.

Telemetry (PUB, default ``tcp://127.0.0.1:9871``)
    The loop hands every log row to :meth:`TelemetryPublisher.on_sample`. On all but one sample
    in ``decimation`` that is a test of the alarm bits, one decrement and a return; on the
    others the row is copied into a preallocated ring, as the log does. It never touches a
    socket, takes no lock and never waits. A thread of its own reads the ring and publishes
    each row with ``NOBLOCK`` on a PUB socket whose send queue holds
    ``runtime.telemetry_high_water`` messages per subscriber: a slow or stalled subscriber
    loses messages, the loop never notices. Rows the thread did not get to before the ring came
    round again are counted (``overwritten``), not sent late.

    Messages are two frames, a topic and a UTF-8 JSON object (NaN is sent as ``null``):

    ``sample``
        ``{"v": 1, <every field of headmotion.runtime.logs.ROW_FIELDS>: number | null,
        "procedure": state name, "supervisor": ARMED | HOLD | RETRACT | DISABLE,
        "alarm_names": [names of the alarms set in "alarms"]}``, at ``runtime.telemetry_rate_hz``
        (the control rate divided by a whole number). Every field is that of the sample sent,
        except ``alarms``: the alarms raised on any sample since the previous message, so that
        an alarm of one sample (an operator request, an overrun) is never lost to decimation.
    ``status``
        ``{"v": 1, "rate_hz", "decimation", "published", "overwritten", "send_errors",
        "commands": the command channel's endpoint or null, "fields": ROW_FIELDS}``, once a
        second and at the start.

Commands (REP, default ``tcp://127.0.0.1:9872``)
    A request is one frame of at most ``runtime.command_max_bytes`` bytes holding a JSON object
    with the key ``request`` (``"RETRACT"``, ``"HOLD"`` or ``"REARM"``) and, only for REARM
    and then required, ``"confirm": true``. Nothing else is accepted: a setpoint, any other key
    or value, bad JSON, several frames or a longer message get ``{"ok": false, "error": ...}``
    and are counted, never forwarded. An accepted request is handed to
    :meth:`headmotion.runtime.loop.RequestSource.submit` and answered ``{"ok": true, "request":
    NAME}``; the supervisor takes it at the next sample and decides (a re-arm is refused while
    a trip condition stands). A message larger than 16 times the limit closes the connection
    (ZeroMQ's ``MAXMSGSIZE``) without an answer.

Both bind only to loopback (127.0.0.0/8): the channels carry no authentication, so another host
reaches them through an SSH tunnel, never directly. Port 0 binds any free port; the bound
endpoint is reported.
"""

from __future__ import annotations

import ipaddress
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zmq

from headmotion.config import Config
from headmotion.errors import UserError
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.runtime.logs import N_ROW, ROW, ROW_FIELDS

DEFAULT_TELEMETRY = "tcp://127.0.0.1:9871"
DEFAULT_COMMANDS = "tcp://127.0.0.1:9872"
TOPIC_SAMPLE = b"sample"
TOPIC_STATUS = b"status"
VERSION = 1
RING_ROWS = 256
"""Rows between the loop and the publishing thread: 5 s at 50 Hz."""
POLL_S = 0.01
"""How often the publishing thread looks at the ring."""
STATUS_INTERVAL_S = 1.0
COMMAND_POLL_MS = 50
OVERSIZE_FACTOR = 16
"""Messages longer than this many times ``command_max_bytes`` close the connection."""
REQUESTS = {
    "RETRACT": sup.REQUEST_RETRACT,
    "HOLD": sup.REQUEST_HOLD,
    "REARM": sup.REQUEST_REARM,
}
REJECTIONS_LOGGED = 20
"""Rejected commands written to the event log, at most (the rest are only counted), so that
garbage cannot crowd the safety events out of the log's queue."""


@dataclass(frozen=True)
class Endpoint:
    """A TCP endpoint on loopback."""

    host: str
    port: int

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"


def parse_endpoint(option: str, text: str, loopback_only: bool = True) -> Endpoint:
    """``tcp://HOST:PORT``; ``HOST`` must be a loopback address (or ``localhost``) unless
    ``loopback_only`` is false (the dashboard connecting to a tunnel, say).

    Parameters
    ----------
    option
        The option's name, for messages.
    text
        The endpoint.
    loopback_only
        Refuse a host off loopback.

    Returns
    -------
    Endpoint
        The host and port.

    Raises
    ------
    UserError
        For any other form, a port outside 0-65535, or a host off loopback.
    """
    prefix = "tcp://"
    if not text.startswith(prefix) or ":" not in text[len(prefix) :]:
        raise UserError(
            f"{option} {text!r}: expected tcp://HOST:PORT (for example {prefix}127.0.0.1:9871)"
        )
    host, _, port_text = text[len(prefix) :].rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise UserError(f"{option} {text!r}: the port must be a whole number") from None
    if not 0 <= port <= 65535:
        raise UserError(f"{option} {text!r}: the port must be from 0 to 65535 (0: any free port)")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        if loopback_only:
            raise UserError(
                f"{option} {text!r}: give a loopback IP address such as 127.0.0.1"
            ) from None
        if not host:
            raise UserError(f"{option} {text!r}: no host") from None
        return Endpoint(host, port)
    if loopback_only and not address.is_loopback:
        raise UserError(
            f"{option} {text!r}: the telemetry and command channels bind to loopback only "
            "(they carry no authentication); reach them from another host through an SSH tunnel"
        )
    if address.version == 6:
        host = f"[{address}]"
    return Endpoint(str(host), port)


def decimation_for(config: Config) -> int:
    """Control samples per telemetry message: the control rate over the telemetry rate.

    Parameters
    ----------
    config
        The configuration (the control rate, ``runtime.telemetry_rate_hz``).

    Returns
    -------
    int
        At least 1.
    """
    ratio = config.control_rate_hz / config.runtime.telemetry_rate_hz
    return max(1, round(ratio))


def _bound(socket: zmq.Socket[bytes]) -> str:
    endpoint = socket.getsockopt(zmq.LAST_ENDPOINT)
    return endpoint.decode() if isinstance(endpoint, bytes) else str(endpoint)


def bind(socket: zmq.Socket[bytes], option: str, endpoint: Endpoint) -> str:
    """Bind ``socket`` and return the endpoint it got (port 0: a free port).

    Parameters
    ----------
    socket
        A ZeroMQ socket.
    option
        The option's name, for messages.
    endpoint
        Where to bind.

    Returns
    -------
    str
        The bound endpoint's URL.

    Raises
    ------
    UserError
        When the address cannot be bound (in use, say).
    """
    try:
        if endpoint.port == 0:
            socket.bind_to_random_port(f"tcp://{endpoint.host}")
        else:
            socket.bind(endpoint.url)
    except zmq.ZMQError as exc:
        raise UserError(f"{option} {endpoint.url}: cannot bind there ({exc.strerror})") from None
    return _bound(socket)


def _json_number(value: float) -> float | None:
    return value if math.isfinite(value) else None


def sample_message(row: np.ndarray) -> dict[str, Any]:
    """The JSON object of one telemetry sample (see the module notes).

    Parameters
    ----------
    row
        One log row (:data:`~headmotion.runtime.logs.ROW`).

    Returns
    -------
    dict
        The row's fields, the state names and the alarm names.
    """
    values = [_json_number(v) for v in row.tolist()]
    message: dict[str, Any] = {"v": VERSION, **dict(zip(ROW_FIELDS, values, strict=True))}
    step = int(row[ROW.procedure_state])
    mode = int(row[ROW.supervisor_state])
    message["procedure"] = steps.STATE_NAMES[step] if 0 <= step < len(steps.STATE_NAMES) else "?"
    message["supervisor"] = sup.MODE_NAMES[mode] if 0 <= mode < len(sup.MODE_NAMES) else "?"
    message["alarm_names"] = sup.alarm_names(int(row[ROW.alarms]))
    return message


class TelemetryPublisher:
    """The loop's ``on_sample``: every ``decimation``-th row goes out on a PUB socket.

    Parameters
    ----------
    context
        The ZeroMQ context.
    endpoint
        Where to bind (port 0: any free port; :attr:`endpoint` is the bound one).
    decimation
        Publish one row in this many.
    high_water
        Messages queued per subscriber before new ones are dropped.
    commands
        The command channel's endpoint, announced in the status messages.
    """

    def __init__(
        self,
        context: zmq.Context[Any],
        endpoint: Endpoint,
        decimation: int,
        high_water: int,
        commands: str | None = None,
        option: str = "--telemetry",
        status_interval_s: float = STATUS_INTERVAL_S,
    ) -> None:
        if decimation < 1:
            raise ValueError("decimation must be at least 1")
        self.decimation = decimation
        self.ring = np.zeros((RING_ROWS, N_ROW))
        self.head = 0  # rows the loop has put in the ring
        self.read = 0  # rows the thread has taken
        self.published = 0
        self.overwritten = 0
        self.send_errors = 0
        self.commands = commands
        self.rate_hz: float | None = None  # set by the owner, who knows the control rate
        self._countdown = 1  # the first row goes out
        self._alarms = 0  # the alarms raised since the last row that went out
        self._status_interval_s = status_interval_s
        self._socket = context.socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, high_water)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            self.endpoint = bind(self._socket, option, endpoint)
        except UserError:
            self._socket.close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="headmotion-telemetry", daemon=True)

    # -- the loop's side: a decrement, and every N-th sample a copy -------------------------

    def on_sample(self, row: np.ndarray) -> None:
        """Take one log row (the loop's call: no socket, no lock, no wait).

        Parameters
        ----------
        row
            The row (:data:`~headmotion.runtime.logs.ROW`).
        """
        alarms = row[ROW.alarms]
        if alarms:  # one-sample alarms (an operator request, an overrun) must not be lost
            self._alarms |= int(alarms)
        self._countdown -= 1
        if self._countdown:
            return
        self._countdown = self.decimation
        slot = self.ring[self.head % RING_ROWS]
        slot[:] = row
        slot[ROW.alarms] = self._alarms
        self._alarms = 0
        self.head += 1

    # -- the publishing thread ----------------------------------------------------------------

    def start(self) -> TelemetryPublisher:
        """Start the publishing thread.

        Returns
        -------
        TelemetryPublisher
            Itself.
        """
        self._thread.start()
        return self

    def _send(self, topic: bytes, document: dict[str, Any]) -> None:
        try:
            self._socket.send_multipart(
                [topic, json.dumps(document, allow_nan=False).encode("utf-8")], flags=zmq.NOBLOCK
            )
        except (zmq.ZMQError, ValueError):
            self.send_errors += 1
        else:
            if topic == TOPIC_SAMPLE:
                self.published += 1

    def status(self) -> dict[str, Any]:
        """The status message (see the module notes).

        Returns
        -------
        dict
            Rate, decimation and the counts.
        """
        return {
            "v": VERSION,
            "rate_hz": self.rate_hz,
            "decimation": self.decimation,
            "published": self.published,
            "overwritten": self.overwritten,
            "send_errors": self.send_errors,
            "commands": self.commands,
            "fields": list(ROW_FIELDS),
        }

    def _drain(self) -> None:
        head = self.head
        if head - self.read > RING_ROWS:
            self.overwritten += head - self.read - RING_ROWS
            self.read = head - RING_ROWS
        while self.read < head:
            row = self.ring[self.read % RING_ROWS].copy()
            if self.head - self.read > RING_ROWS:  # came round while it was copied
                self.overwritten += 1
            else:
                self._send(TOPIC_SAMPLE, sample_message(row))
            self.read += 1

    def _run(self) -> None:
        next_status = 0.0
        while not self._stop.wait(POLL_S):
            self._drain()
            now = time.monotonic()
            if now >= next_status:
                self._send(TOPIC_STATUS, self.status())
                next_status = now + self._status_interval_s
        self._drain()

    def close(self) -> None:
        """Publish what is left and close the socket."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._socket.close(linger=0)


def parse_command(frames: list[bytes], max_bytes: int) -> tuple[int, str, str]:
    """Check one command message; returns (request code, name, error), code 0 when rejected.

    Only the supervisor's safety requests pass: ``{"request": "RETRACT"}``, ``{"request":
    "HOLD"}`` and ``{"request": "REARM", "confirm": true}``.

    Parameters
    ----------
    frames
        The message's frames.
    max_bytes
        The largest message taken.

    Returns
    -------
    code, name, error
        The request code (0 when rejected), its name, and why it was rejected.
    """
    if len(frames) != 1:
        return 0, "", f"one frame expected, got {len(frames)}"
    data = frames[0]
    if len(data) > max_bytes:
        return 0, "", f"message of {len(data)} bytes; at most {max_bytes}"
    try:
        document = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return 0, "", "not a JSON object"
    if not isinstance(document, dict):
        return 0, "", "not a JSON object"
    unknown = sorted(set(document) - {"request", "confirm"})
    if unknown:
        shown = ", ".join(repr(key)[:40] for key in unknown[:3])
        return 0, "", f"unknown key(s) {shown}: only 'request' and 'confirm' (no setpoints)"
    name = document.get("request")
    if not isinstance(name, str) or name not in REQUESTS:
        return 0, "", f"request {str(name)[:40]!r}: allowed RETRACT, HOLD, REARM"
    confirm = document.get("confirm", None)
    if "confirm" in document and not isinstance(confirm, bool):
        return 0, "", "confirm must be true or false"
    if name == "REARM" and confirm is not True:
        return 0, "", 'REARM needs "confirm": true'
    if name != "REARM" and "confirm" in document:
        return 0, "", f"{name} takes no confirm"
    return REQUESTS[name], name, ""


class CommandServer:
    """The command channel: a REP socket whose thread forwards only safety requests.

    Parameters
    ----------
    context
        The ZeroMQ context.
    endpoint
        Where to bind (port 0: any free port; :attr:`endpoint` is the bound one).
    requests
        The loop's :class:`~headmotion.runtime.loop.RequestSource`.
    max_bytes
        Longest request accepted.
    on_command
        Called as ``on_command(t_s, "command", state, "", detail)`` for every accepted request
        (state: its name) and the first :data:`REJECTIONS_LOGGED` rejected ones (state
        ``rejected``, the reason in ``detail``): the run log's ``event``.
    clock
        The ``t_s`` of those events, read when the request arrives, before it is forwarded
        (default 0).
    """

    def __init__(
        self,
        context: zmq.Context[Any],
        endpoint: Endpoint,
        requests: Any,
        max_bytes: int,
        on_command: Callable[..., None] | None = None,
        option: str = "--commands",
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.requests = requests
        self.max_bytes = max_bytes
        self.accepted = 0
        self.rejected = 0
        self.on_command = on_command
        self.clock = clock if clock is not None else (lambda: 0.0)
        self._socket = context.socket(zmq.REP)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.MAXMSGSIZE, OVERSIZE_FACTOR * max_bytes)
        self._socket.setsockopt(zmq.SNDTIMEO, 0)
        try:
            self.endpoint = bind(self._socket, option, endpoint)
        except UserError:
            self._socket.close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="headmotion-commands", daemon=True)

    def start(self) -> CommandServer:
        """Start the serving thread.

        Returns
        -------
        CommandServer
            Itself.
        """
        self._thread.start()
        return self

    def handle(self, frames: list[bytes]) -> dict[str, Any]:
        """Check, forward and answer one message.

        Parameters
        ----------
        frames
            The message's frames.

        Returns
        -------
        dict
            The reply: ``ok`` and the request, or the error.
        """
        # the time is read before the loop can take the request: the event's t_s is never
        # after the sample that acts on it, however long this thread waits for the GIL
        arrived = self.clock()
        code, name, error = parse_command(frames, self.max_bytes)
        if code and not self.requests.submit(code):
            code, error = 0, f"{name}: not taken by the loop"
        if code:
            self.accepted += 1
            self._note(arrived, name, json.dumps({"request": name}))
            return {"ok": True, "request": name}
        self.rejected += 1
        if self.rejected <= REJECTIONS_LOGGED:
            self._note(arrived, "rejected", json.dumps({"error": error}))
        return {"ok": False, "error": error}

    def _note(self, t_s: float, state: str, detail: str) -> None:
        if self.on_command is not None:
            self.on_command(t_s, "command", state, "", detail)

    def _run(self) -> None:
        poller = zmq.Poller()
        poller.register(self._socket, zmq.POLLIN)
        while not self._stop.is_set():
            if not poller.poll(COMMAND_POLL_MS):
                continue
            try:
                frames = self._socket.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.ZMQError:
                continue
            reply = self.handle(frames)
            try:
                self._socket.send(json.dumps(reply).encode("utf-8"), flags=zmq.NOBLOCK)
            except zmq.ZMQError:
                pass  # the asker has gone; REP is ready for the next one either way

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._socket.close(linger=0)


class RuntimeChannels:
    """The telemetry publisher and the command server of one run, opened and closed together.

    Parameters
    ----------
    config
        ``runtime.telemetry_rate_hz``, ``telemetry_high_water``, ``command_max_bytes``.
    requests
        The loop's request source.
    telemetry, commands
        Endpoints, or ``None`` for off.
    fallback
        For an endpoint given by default rather than by the user: when its port is taken, bind
        any free port instead (the caller reports which).
    on_command
        The run log's ``event`` (command events), or ``None``.
    """

    def __init__(
        self,
        config: Config,
        requests: Any,
        telemetry: Endpoint | None,
        commands: Endpoint | None,
        fallback: tuple[bool, bool] = (False, False),
        on_command: Callable[..., None] | None = None,
    ) -> None:
        self.context: zmq.Context[Any] = zmq.Context()
        self.publisher: TelemetryPublisher | None = None
        self.server: CommandServer | None = None
        self.fell_back: list[str] = []
        runtime = config.runtime
        try:
            if commands is not None:
                self.server = self._open(
                    lambda e: CommandServer(
                        self.context,
                        e,
                        requests,
                        runtime.command_max_bytes,
                        on_command,
                        clock=self.device_time,
                    ),
                    commands,
                    fallback[1],
                    "--commands",
                )
            if telemetry is not None:
                self.publisher = self._open(
                    lambda e: TelemetryPublisher(
                        self.context,
                        e,
                        decimation_for(config),
                        runtime.telemetry_high_water,
                        self.server.endpoint if self.server is not None else None,
                    ),
                    telemetry,
                    fallback[0],
                    "--telemetry",
                )
                self.publisher.rate_hz = config.control_rate_hz / self.publisher.decimation
        except BaseException:
            self.close()
            raise

    def _open(
        self, make: Callable[[Endpoint], Any], endpoint: Endpoint, fallback: bool, option: str
    ) -> Any:
        try:
            return make(endpoint)
        except UserError:
            if not fallback:
                raise
            self.fell_back.append(option)
            return make(Endpoint(endpoint.host, 0))

    def device_time(self) -> float:
        """The device time of the last row telemetry took, s (0 without telemetry).

        Returns
        -------
        float
            The time, s.
        """
        publisher = self.publisher
        if publisher is None or publisher.head == 0:
            return 0.0
        return float(publisher.ring[(publisher.head - 1) % RING_ROWS, ROW.t_s])

    @property
    def on_sample(self) -> Callable[[np.ndarray], None] | None:
        return self.publisher.on_sample if self.publisher is not None else None

    def describe(self) -> dict[str, Any]:
        """The bound endpoints, for the console and the run log.

        Returns
        -------
        dict
            The telemetry and command endpoints, and the telemetry rate.
        """
        return {
            "telemetry": self.publisher.endpoint if self.publisher is not None else None,
            "rate_hz": self.publisher.rate_hz if self.publisher is not None else None,
            "commands": self.server.endpoint if self.server is not None else None,
        }

    def start(self) -> RuntimeChannels:
        """Start the channels' threads.

        Returns
        -------
        RuntimeChannels
            Itself.
        """
        if self.server is not None:
            self.server.start()
        if self.publisher is not None:
            self.publisher.start()
        return self

    def close(self) -> None:
        if self.publisher is not None:
            self.publisher.close()
        if self.server is not None:
            self.server.close()
        self.context.term()

    def counts(self) -> dict[str, int]:
        """What went through: published, overwritten, commands accepted and rejected.

        Returns
        -------
        dict
            The counts by name.
        """
        return {
            "published": self.publisher.published if self.publisher is not None else 0,
            "overwritten": self.publisher.overwritten if self.publisher is not None else 0,
            "commands_accepted": self.server.accepted if self.server is not None else 0,
            "commands_rejected": self.server.rejected if self.server is not None else 0,
        }


def channel_endpoints(
    telemetry: str | None, commands: str | None, no_telemetry: bool, no_commands: bool
) -> tuple[Endpoint | None, Endpoint | None, tuple[bool, bool]]:
    """The endpoints of ``headmotion run --telemetry/--commands/--no-telemetry/--no-commands``
    and, for each, whether it is the default (which falls back to a free port when taken).

    Parameters
    ----------
    telemetry, commands
        The ``--telemetry`` and ``--commands`` values, or None.
    no_telemetry, no_commands
        The ``--no-telemetry`` and ``--no-commands`` flags.

    Returns
    -------
    telemetry, commands, defaults
        The endpoints (None when off) and whether each is the default.

    Raises
    ------
    UserError
        For a malformed or non-loopback endpoint, or an endpoint given together with its
        ``--no-`` option.
    """
    if no_telemetry and telemetry is not None:
        raise UserError("give --telemetry or --no-telemetry, not both")
    if no_commands and commands is not None:
        raise UserError("give --commands or --no-commands, not both")
    publish = (
        None if no_telemetry else parse_endpoint("--telemetry", telemetry or DEFAULT_TELEMETRY)
    )
    serve = None if no_commands else parse_endpoint("--commands", commands or DEFAULT_COMMANDS)
    return publish, serve, (telemetry is None, commands is None)
